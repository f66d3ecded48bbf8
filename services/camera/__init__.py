"""A real camera on the bus (``ibvs camera``) and recorded footage played back (``ibvs replay``).

Both are the camera half of the robot contract (docs/robot.md, docs/camera.md): node ``camera``,
token ``alive/camera``, ``diag/camera``; ``camera/info`` through
:class:`services.robot.contract.CameraContract`.
"""
