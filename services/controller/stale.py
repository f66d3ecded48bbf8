"""Which input went stale, and who feeds it: the reason of a goal aborted for stale input.

The controller sees ``tags`` (from the detector, which needs ``camera/image`` from the robot's
camera) and ``imu`` (from the robot's vehicle). The robot is a camera and a vehicle
(docs/robot.md): one process (the sim, token ``alive/robot``) or two (``alive/camera``,
``alive/vehicle``). Both inputs stopping means the robot stopped; tags alone means the detector,
or the camera when the robot's two roles are separate processes and the camera's token is gone.
"""

from __future__ import annotations

from collections.abc import Mapping


def stale_reason(tags_age_s: float, imu_age_s: float | None, stale_timeout_s: float, *,
                 alive: Mapping[str, bool | None] | None = None, one_process: bool | None = None) -> str:
    """The abort message. ``tags_age_s`` / ``imu_age_s`` are WALL seconds since the last message
    (``imu_age_s`` None: no imu ever). ``alive``: part ('camera', 'vehicle', 'detector') -> its
    liveliness token is up (None: unknown). ``one_process``: the robot is one process
    (``alive/robot``, the sim), None when unknown."""
    alive = alive or {}
    head = f"stale input after {tags_age_s:.1f} s wall (stale_timeout {stale_timeout_s:g} s): "
    imu_stale = imu_age_s is None or imu_age_s >= min(tags_age_s, stale_timeout_s) * 0.5
    imu_txt = "never received" if imu_age_s is None else f"none for {imu_age_s:.1f} s"
    camera_gone, vehicle_gone = alive.get("camera") is False, alive.get("vehicle") is False
    if one_process is not False and (imu_stale or (camera_gone and vehicle_gone)):
        gone = " (its liveliness token alive/robot is gone)" if camera_gone and vehicle_gone else ""
        return (head + f"no camera images (so no tags for {tags_age_s:.1f} s) and no imu ({imu_txt}): "
                f"the robot, which feeds camera/image and imu, stopped{gone}: is the robot running "
                f"(`ibvs sim`, or its drivers)?")
    if camera_gone:
        return (head + f"no camera images, so no tags for {tags_age_s:.1f} s: the robot's camera, which "
                f"feeds camera/image, stopped (its liveliness token alive/camera is gone): is the camera "
                f"driver running?")
    gone = " (its liveliness token alive/detector is gone)" if alive.get("detector") is False else ""
    if one_process is False and imu_stale and not gone:
        vehicle = ("its liveliness token alive/vehicle is gone" if vehicle_gone else "its token is up")
        return (head + f"no tags for {tags_age_s:.1f} s and no imu ({imu_txt}; the vehicle: {vehicle}): "
                f"the camera sends no frames the detector can use, or the detector is stuck: is the camera "
                f"driver streaming and the detector running?")
    return (head + f"no tags for {tags_age_s:.1f} s while imu still arrives: the detector, which feeds "
            f"tags from camera/image, stopped{gone}: is the detector running?")


def vehicle_reason(imu_age_s: float | None, stale_timeout_s: float, *, vehicle_alive: bool | None) -> str:
    """The abort message of a goal whose tags arrive but whose vehicle is silent: no ``imu`` for
    ``stale_timeout_s`` (WALL s; ``imu_age_s`` None: never). ``vehicle_alive``: a token
    ``alive/vehicle`` or ``alive/robot`` is up (None: unknown)."""
    imu_txt = "no imu ever received" if imu_age_s is None else f"no imu for {imu_age_s:.1f} s"
    if vehicle_alive is False:
        who = ("no vehicle on this robot (no alive/vehicle or alive/robot token): nothing obeys cmd_vel. "
               "Start the vehicle's driver; a camera alone (a desk, a replay) servos open loop only with "
               "`ibvs controller --dry-run`")
    else:
        who = ("the robot's vehicle, which feeds imu and obeys cmd_vel, sends no imu"
               + (" (its token is up)" if vehicle_alive else "") + ": is the vehicle driver connected?")
    return f"{imu_txt} while tags arrive (stale_timeout {stale_timeout_s:g} s): {who}"
