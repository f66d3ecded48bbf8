"""``ibvs sim``: the simulator service."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import click

from schemas import ROBOT
from services.common.bus import BusError, BusSettings, Node
from services.common.cli_options import bus_options

log = logging.getLogger("ibvs.sim")


def _floats(text: str, n: int | tuple[int, ...], what: str) -> tuple[float, ...]:
    ns = (n,) if isinstance(n, int) else n
    try:
        vals = tuple(float(p) for p in text.split(","))
    except ValueError:
        raise click.BadParameter(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if len(vals) not in ns or not all(math.isfinite(v) for v in vals):
        raise click.BadParameter(f"{what}: expected {' or '.join(map(str, ns))} finite numbers, got {text!r}")
    return vals


def parse_start(text: str) -> tuple[float, float, float, float]:
    """``X,Y,Z,YAW_DEG`` -> (x, y, z, yaw rad)."""
    x, y, z, yaw_deg = _floats(text, 4, "--start X,Y,Z,YAW_DEG")
    return x, y, z, math.radians(yaw_deg)


def parse_hide(text: str):  # -> TagHide
    from services.sim.disturbances import TagHide

    parts = text.split(":")
    if len(parts) != 3:
        raise click.BadParameter(f"--hide-tag: expected ID:T0:T1, got {text!r}")
    try:
        return TagHide(int(parts[0]), float(parts[1]), float(parts[2]))
    except ValueError as exc:
        raise click.BadParameter(f"--hide-tag {text!r}: {exc}") from None


@click.command("sim")
@click.option("--mode", type=click.Choice(["realtime", "lockstep"]), default="realtime", show_default=True,
              help="realtime: paced to the wall clock. lockstep: frame k+1 only after the cmd_vel "
                   "answering frame k (or the timeout); bit-reproducible.")
@click.option("--world", "world_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="World YAML (tags, ground, light). Default: the packaged default world.")
@click.option("--camera-rate", type=float, default=30.0, show_default=True, help="Camera frames per sim s.")
@click.option("--width", type=int, default=640, show_default=True, help="Image width, px.")
@click.option("--height", type=int, default=480, show_default=True, help="Image height, px.")
@click.option("--fov", "fov_deg", type=float, default=100.0, show_default=True,
              help="Horizontal field of view, deg.")
@click.option("--supersample", type=click.IntRange(1, 4), default=None,
              help="Render SxS points per pixel and average them (a sensor pixel's area "
                   "integration: unbiased corners on axis-aligned tags). Default: 2 on a pinhole "
                   "camera, 1 (GL's point sampling) with --distortion.")
@click.option("--supersample-tags/--supersample-frame", default=None,
              help="With S > 1: integrate over the pixel area only around the tags (the default on a "
                   "pinhole camera: the same tag pixels, the rest point-sampled, or the ground's one "
                   "level when the whole view is ground; at 640x480 no more than point sampling), or "
                   "over the whole frame (~S^2 render time).")
@click.option("--draw-tags/--gl-tags", default=None,
              help="Around the tags, when the whole view is ground and tags: draw each print without "
                   "GL, 4x4 points a pixel (the default: about half GL's CPU, corners as accurate), or "
                   "render the windows with GL at S x S points.")
@click.option("--distortion", default=None, metavar="MODEL:K1,K2,...",
              help="A distorted lens, published in camera/info: plumb_bob:k1,k2,p1,p2[,k3], "
                   "rational_polynomial:k1,k2,p1,p2,k3,k4,k5,k6 or equidistant:k1,k2,k3,k4 (fisheye), "
                   "e.g. plumb_bob:-0.3,0.09,0,0,0. GL renders a wider pinhole image, remapped per frame.")
@click.option("--start", default="0,0,1,0", show_default=True, metavar="X,Y,Z,YAW_DEG",
              help="Initial body pose (m, world; yaw deg).")
@click.option("--noise", type=float, default=0.0, show_default=True,
              help="Camera Gaussian noise sigma on the 0..1 gray scale (the thesis tested 0.1).")
@click.option("--wind", default="0,0,0", show_default=True, metavar="VX,VY[,VZ]",
              help="Constant wind velocity, m/s, world frame.")
@click.option("--gust", type=float, default=0.0, show_default=True,
              help="Wind gust standard deviation, m/s (Ornstein-Uhlenbeck, 2 s correlation).")
@click.option("--hide-tag", "hide", multiple=True, metavar="ID:T0:T1",
              help="Hide tag ID from the camera between T0 and T1 s of episode time (repeatable).")
@click.option("--lockstep-timeout", type=float, default=2.0, show_default=True,
              help="Lockstep: wall s to wait for a frame's cmd_vel before going on (a miss).")
@click.option("--latency", type=float, default=0.0, show_default=True, metavar="S",
              help="Lockstep: sim s from a frame's capture until the cmd_vel answering it acts, "
                   "rounded to physics steps, 0 .. one camera period. One period (0.0333 at 30 Hz) "
                   "renders the next frame while this one is detected: faster (docs/speed.md).")
@click.option("--imu-rate", type=click.FloatRange(min=0.0), default=None, metavar="HZ",
              help="IMU samples per sim s between camera frames (default: the simulator's 100 Hz); one "
              "sample is always published at each frame's exact stamp, the one the controller uses. "
              "0: only those (each imu message costs ~0.3 ms of CPU across the bus in a flight, "
              "docs/speed.md; a lockstep speed run or a fleet needs no others).")
@click.option("--stats-period", type=float, default=5.0, show_default=True,
              help="Wall s between stats log lines (frames, misses, drops, latency).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the random disturbances.")
@click.option("--mavlink", "mavlink_urls", multiple=True, metavar="URL",
              help="Give the sim a MAVLink face (a stand-in PX4, realtime only; docs/mavlink.md): "
                   "udp://HOST:PORT sends to a companion listening there, as PX4 SITL does on 14540; "
                   "udpin://HOST:PORT listens (a GCS link). Repeatable. The sim is then the robot's "
                   "camera only (Node 'camera'); `ibvs vehicle mavlink` is its vehicle.")
@bus_options
def sim(mode: str, world_file: Path | None, camera_rate: float, width: int, height: int, fov_deg: float,
        supersample: int | None, supersample_tags: bool | None, draw_tags: bool | None,
        distortion: str | None, start: str,
        noise: float, wind: str, gust: float,
        hide: tuple[str, ...], lockstep_timeout: float, latency: float, imu_rate: float | None,
        stats_period: float, seed: int,
        mavlink_urls: tuple[str, ...], settings: BusSettings) -> None:
    """MuJoCo quadrotor with hector-like velocity control, a downward camera and AprilTags."""
    logging.getLogger("OpenGL").setLevel(logging.WARNING)  # PyOpenGL's import chatter
    import cv2

    # The renderer's colour conversion, flip and block means take ~0.2 ms a frame on one thread;
    # OpenCV's pool (one worker per core) spun for ~1.4 ms of CPU a frame after them (measured
    # per thread in a lockstep flight), CPU taken from the detector and the other robots.
    cv2.setNumThreads(1)
    from services.common.lens import parse_distortion
    from services.sim.camera import CameraConfig
    from services.sim.disturbances import Disturbances, Wind
    from services.sim.service import LoopConfig, run_service
    from services.sim.simulator import Simulator, check_pose
    from services.sim.world import WorldError, load_world

    x, y, z, yaw = parse_start(start)
    why = check_pose(x, y, z, yaw)
    if why is not None:
        raise click.BadParameter(f"--start: {why}")
    wv = _floats(wind, (2, 3), "--wind VX,VY[,VZ]")
    if lockstep_timeout <= 0 or not math.isfinite(lockstep_timeout):
        raise click.BadParameter("--lockstep-timeout must be > 0")
    if not math.isfinite(latency) or latency < 0:
        raise click.BadParameter(f"--latency {latency}: must be >= 0 s")
    if latency > 0 and mode != "lockstep":
        raise click.BadParameter("--latency is a lockstep option (in realtime the latency is the "
                                 "pipeline's own)", param_hint="--latency")
    try:
        world = load_world(world_file)
        lens_model, coeffs = parse_distortion(distortion) if distortion else ("plumb_bob", ())
        camera = CameraConfig(width=width, height=height, fov_deg=fov_deg, rate_hz=camera_rate,
                              supersample=supersample, supersample_tags=supersample_tags,
                              draw_tags=draw_tags, distortion_model=lens_model, distortion=coeffs)
        dist = Disturbances(wind=Wind(velocity=(wv[0], wv[1], wv[2] if len(wv) > 2 else 0.0),
                                      gust_sigma=gust),
                            camera_noise_sigma=noise, hide=tuple(parse_hide(h) for h in hide))
    except WorldError as exc:
        raise click.ClickException(str(exc)) from None
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
    try:
        sim = Simulator(world=world, camera=camera, disturbances=dist, seed=seed, start=(x, y, z, yaw),
                        **({} if imu_rate is None else {"imu_rate_hz": imu_rate}))
    except ValueError as exc:
        raise click.ClickException(str(exc)) from None
    latency_steps = round(latency / sim.dt)
    if latency_steps > sim.steps_per_frame:
        period = sim.steps_per_frame * sim.dt
        sim.close()
        raise click.BadParameter(f"--latency {latency}: at most one camera period ({period:.4f} s)")
    face = None
    if mavlink_urls:
        if mode != "realtime":
            sim.close()
            raise click.BadParameter("the MAVLink face runs in realtime only", param_hint="--mavlink")
        face = _mavlink_face(mavlink_urls, sim)
    try:
        # with a MAVLink face the sim is the camera; the MAVLink driver is the vehicle
        with Node(ROBOT if face is None else "camera", settings) as node:
            cfg = LoopConfig(mode=mode, lockstep_timeout_s=lockstep_timeout,  # type: ignore[arg-type]
                             stats_period_s=max(0.1, stats_period), latency_steps=latency_steps)
            run_service(sim, node, cfg, face)
    except BusError as exc:
        raise click.ClickException(str(exc)) from None
    finally:
        if face is not None:
            face.close()
        sim.close()


def _mavlink_face(urls: tuple[str, ...], sim):
    from services.mavlink.link import LinkError, open_link, parse_url
    from services.sim.mavlink_face import COMPONENT_ID, SYSTEM_ID, Px4StandIn

    links = []
    try:
        for url in urls:
            links.append(open_link(parse_url(url, udp="udpout"), source_system=SYSTEM_ID,
                                   source_component=COMPONENT_ID))
    except LinkError as exc:
        for c in links:
            c.close()
        sim.close()
        raise click.BadParameter(str(exc), param_hint="--mavlink") from None
    return Px4StandIn(links)


command = sim  # what ``ibvs`` loads (services.task_cli.cli.COMMANDS)
