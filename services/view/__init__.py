"""``ibvs view``: the web console. Watch the flight live, click a tag in the camera picture, servo.

- :mod:`services.view.server`: aiohttp app (page, static assets, one WebSocket per tab).
- :mod:`services.view.bridge`: the bus client (subscribed only while a page watches).
- :mod:`services.view.page`: wire messages -> the page's JSON; the frame packet.
- :mod:`services.view.form`: the page's forms -> Goal / ResetRequest, with the messages it shows.
- ``static/``: the page itself (HTML, CSS, JS; no CDN, no build step).
"""
