"""A robot driver from outside the project: a desk camera (``ibvs camera``) with fixed arguments."""

from services.robot.drivers import Child, Driver, Launch


def _children(launch: Launch) -> list[Child]:
    return [Child("camera", ["camera", "--source", "0", *launch.args], "camera")]


DESK = Driver("desk", "a plug-in's desk camera (tests/plugin_pkg)", _children, roles=("camera",))
