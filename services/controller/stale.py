"""Which input went stale, and who feeds it: the reason of a goal aborted for stale input.

The controller sees ``tags`` (from the detector, which needs ``camera/image`` from the sim) and
``imu`` (from the sim, or a real robot's driver). Both stopping means their common source, the
sim, stopped; tags alone means the detector (or the images reaching it).
"""

from __future__ import annotations


def stale_reason(tags_age_s: float, imu_age_s: float | None, stale_timeout_s: float, *,
                 sim_alive: bool | None = None, detector_alive: bool | None = None) -> str:
    """The abort message: ``tags_age_s`` / ``imu_age_s`` are WALL seconds since the last
    message (``imu_age_s`` None: no imu ever); ``*_alive``: the services' liveliness tokens
    (None: unknown)."""
    head = f"stale input after {tags_age_s:.1f} s wall (stale_timeout {stale_timeout_s:g} s): "
    imu_stale = imu_age_s is None or imu_age_s >= min(tags_age_s, stale_timeout_s) * 0.5
    if imu_stale or sim_alive is False:
        imu_txt = "never received" if imu_age_s is None else f"none for {imu_age_s:.1f} s"
        gone = " (its liveliness token alive/sim is gone)" if sim_alive is False else ""
        return (head + f"no camera images (so no tags for {tags_age_s:.1f} s) and no imu ({imu_txt}): "
                f"the sim, which feeds camera/image and imu, stopped{gone}: is the sim running?")
    gone = " (its liveliness token alive/detector is gone)" if detector_alive is False else ""
    return (head + f"no tags for {tags_age_s:.1f} s while imu still arrives: the detector, which feeds "
            f"tags from camera/image, stopped{gone}: is the detector running?")
