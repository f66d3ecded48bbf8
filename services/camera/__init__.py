"""A real camera on the bus (``ibvs camera``); recorded footage is played back by ``ibvs replay``
(services/task_cli/replay.py, a tool: it reads recordings and runs the detector to compare).

The driver is the camera half of the robot contract; replay publishes the same way (docs/robot.md,
docs/camera.md): node ``camera``, token ``alive/camera``, ``diag/camera``; ``camera/info`` through
:class:`services.robot.contract.CameraContract`.
"""
