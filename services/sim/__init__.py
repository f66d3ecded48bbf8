"""The simulator (``ibvs sim``): a MuJoCo quadrotor with hector-like velocity control, a rendered
downward camera and AprilTags on the ground. Replaces the thesis' Gazebo + hector_quadrotor.

Public API (import from the submodules; nothing here needs zenoh except ``service``):

``services.sim.simulator``
    ``Simulator(world=None, camera=CameraConfig(), disturbances=Disturbances(), gains=ControllerGains(),
    quad=QuadParams(), seed=0, dt_max=0.002, start=(x, y, z, yaw), render=True)``: physics +
    controller + camera, no bus. Use it from ONE thread (EGL context).

    - ``reset(x, y, z, yaw) -> t``: at rest at a body pose (m, rad, world); new episode; resets
      the controller, watchdog and disturbance RNGs; ValueError for an invalid pose.
    - ``frame() -> Frame``: render now (``Frame.image`` Image mono8, ``.imu`` and ``.state`` at
      its exact stamp, ``.pixels`` (H, W) uint8); takes the next frame seq.
    - ``step_to_next_frame(cmd: Twist | None) -> Frame``: apply ``cmd`` (None keeps the last),
      step the physics to the next camera time, render. ``Frame.imu_samples`` /
      ``.state_samples`` hold the >= 100 Hz / >= 50 Hz samples in between.
    - ``command(cmd: Twist) -> bool``: set the velocity command (body FLU; False = beyond the
      limits |v| <= 5 m/s, |wz| <= 3.14 rad/s, dropped). Watchdog: none for 0.5 s sim -> hover.
    - ``advance(step, emit)``: lower level: physics up to an episode step, ``emit(Imu | State)``.
    - ``render() -> np.ndarray``, ``imu()``, ``state()``, ``body_pose()``, ``camera_pose()``
      (optical frame in the world), ``camera_info() -> CameraInfo``, ``world_info() -> WorldInfo``.
    - ``time`` (sim s, never goes backwards), ``episode_time``, ``episode``, ``frame_seq``
      (monotonic over the process), ``dt``, ``steps_per_frame``, ``stats`` (SimStats), ``cam``
      (SimCamera: ``K``, ``R_body_opt``, ``t_body_cam``, ``project(points, R, p)``), ``close()``.
    - ``check_command(Twist) -> str | None``, ``check_pose(x, y, z, yaw) -> str | None``.

``services.sim.camera``
    ``CameraConfig(width=640, height=480, fov_deg=100 (horizontal), rate_hz=30, mount_z=-0.035,
    supersample=None, supersample_tags=None, draw_tags=None, distortion_model="plumb_bob",
    distortion=())``
    (``supersample`` S: each pixel the mean of S x S rendered points, a sensor's area integration;
    1 is GL's point sampling; ``supersample_tags``: only in windows around the tags; the default
    is 2, around the tags, on a pinhole camera and 1 with a lens; ``draw_tags``: when the view is
    ground and tags, those windows drawn without GL, 4 x 4 points a pixel
    (``services.sim.tag_drawing``), the default with ``supersample_tags``;
    ``distortion``: a lens, rendered as a wider pinhole image remapped by
    ``services.sim.distortion.LensMaps``, published in ``camera/info``);
    ``SimCamera.from_model(model, cfg)``: intrinsics, lens and mount read back from the compiled model.
``services.sim.world``
    ``load_world(path=None) -> World`` (None = the packaged ``default_world.yaml``: tag 0 at the
    origin, tag 18 at (0.9, 0.45) yaw 30 deg), ``parse_world(dict)``, ``WorldError`` (names the
    field), ``TagSpec.corners_world()`` (black-square corners in the official TL, TR, BR, BL order).
    A tag with yaw 0 has the top of its print toward world +x: a yaw-0 robot sees it upright.
``services.sim.tags``
    ``official_tag_image(id)``, ``opencv_to_official(corners)``: OpenCV's 36h11 images are the
    official ones rotated 180 deg, so OpenCV reports an upright tag's corners starting at the
    official bottom-right; roll by 2 to get TL, TR, BR, BL of the print.
``services.sim.control``
    Pure cascade: ``velocity_loop`` -> ``attitude_loop`` -> ``Mixer``; ``Controller`` bundles them;
    ``ControllerGains`` (P velocity loop plus a disturbance observer for wind, tilt limit 0.785 rad).
``services.sim.disturbances``
    ``Disturbances(wind=Wind(velocity, gust_sigma), camera_noise_sigma, hide=(TagHide(id, t0, t1),))``.
``services.sim.service``
    ``run_service(sim, node, LoopConfig(mode="realtime" | "lockstep", lockstep_timeout_s=2.0))``
    -> ``LoopStats``; the bus contract is in that module's docstring.
"""

import os

# MuJoCo picks its GL backend at import: offscreen EGL unless the user chose otherwise.
os.environ.setdefault("MUJOCO_GL", "egl")
