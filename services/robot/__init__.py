"""What a robot is to this stack (docs/robot.md): a camera and a vehicle, and the parts every
driver must get right, written once.

- :mod:`services.robot.commander`: who commands the vehicle (the controller's :class:`Commander`
  token and the vehicle's :class:`CommanderLock`).
- :mod:`services.robot.contract`: the vehicle's and the camera's duties on the bus: commander
  lock, command watchdog, ceiling check, ``robot/info``, the periodic ``camera/info``.
- :mod:`services.robot.drivers`: the robots ``ibvs up --driver`` can start, one registration each.
"""
