"""Foxglove: the bus's messages as Foxglove channels (one conversion, two sinks).

- :mod:`services.foxglove.convert`: pure functions, wire model -> Foxglove messages; the recorder
  (``ibvs record``) writes them to MCAP and the live server (``ibvs foxglove``) sends them.
- :mod:`services.foxglove.live`: the WebSocket server on the bus (channels, services, parameters).
"""
