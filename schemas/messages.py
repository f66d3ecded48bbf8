"""Every message on the wire. The single source of truth: no service builds message dicts by hand.

Conventions (all messages):
- Time: ``Header.stamp`` is SIMULATION time in seconds; the sim's clock is the only clock on the wire.
- Quaternions are (x, y, z, w), as in geometry_msgs, unit norm, Hamilton convention.
- World frame: ENU-like, z up, the ground is z = 0. Body frame: FLU (x forward, y left, z up).
- Camera optical frame: x right in the image, y down in the image, z along the optical axis.
- Pixels: OpenCV convention, (u, v) = (column, row), the centre of the top-left pixel is (0, 0).
- Decoding is strict: ints are not accepted for strings, strings not for numbers, NaN/inf are
  rejected wherever a number is required. See :mod:`schemas.codec`.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

# -- base -----------------------------------------------------------------------------------------


class Msg(BaseModel):
    """Base of all wire models: strict types, finite floats, no unknown fields, immutable."""

    model_config = ConfigDict(strict=True, allow_inf_nan=False, extra="forbid", frozen=True)


Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]

TAG_FAMILIES = ("16h5", "25h9", "36h10", "36h11")
TagFamily = Literal["16h5", "25h9", "36h10", "36h11"]
# Number of codes per family (AprilTag 3's tag16h5 .. tag36h11): valid ids are 0 .. n - 1.
TAG_FAMILY_IDS = {"16h5": 30, "25h9": 35, "36h10": 2320, "36h11": 587}

# String bounds: every string on the wire has a maximum length, so that no field can carry
# megabytes that a receiver then echoes into logs, replies and results.
NAME_MAX = 64  # ids, frame names, service names
KEY_MAX = 256  # key expressions, parameter names
TEXT_MAX = 1024  # reasons, messages
Name = Annotated[str, Field(max_length=NAME_MAX)]
Text = Annotated[str, Field(max_length=TEXT_MAX)]


def clip(text: str, limit: int = TEXT_MAX) -> str:
    """``text`` cut to at most ``limit`` characters, saying how much was cut: for every reason
    or message that echoes input (a reply, a result, a log line)."""
    if len(text) <= limit:
        return text
    tail = f"... (+{len(text) - limit} chars cut)"
    return text[: max(0, limit - len(tail))] + tail


def tag_id_range(family: str) -> tuple[int, int]:
    """(lowest, highest) valid id of a tag family."""
    return 0, TAG_FAMILY_IDS[family] - 1


class Header(Msg):
    stamp: NonNeg = Field(description="time of the data, seconds, robot clock (RobotInfo.clock)")
    seq: int = Field(ge=0, description="sequence number; for camera-derived messages the camera frame's seq")
    frame_id: Name = Field(default="", description="frame of the data ('camera_optical', 'body', 'world')")


class Vector3(Msg):
    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 0.0

    def as_list(self) -> list[float]:
        return [self.x, self.y, self.z]


class Quaternion(Msg):
    """Rotation as a unit quaternion (x, y, z, w). Norm is not enforced on the wire: consumers
    that need a rotation check it (a goal with (0, 0, 0, 0) is rejected by the controller with
    a reason, not by the decoder)."""

    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 0.0
    w: Finite = 1.0

    def as_list(self) -> list[float]:
        return [self.x, self.y, self.z, self.w]


class Pose(Msg):
    """Pose of a child frame in a parent frame: position in metres, orientation rotating child
    coordinates into parent coordinates (p_parent = R p_child + t)."""

    position: Vector3 = Field(default_factory=Vector3, description="m, in the parent frame")
    orientation: Quaternion = Field(default_factory=Quaternion, description="child -> parent rotation")


class Point2(Msg):
    u: Finite = Field(description="pixel column (x), OpenCV pixel-centre convention")
    v: Finite = Field(description="pixel row (y), OpenCV pixel-centre convention")


# -- sensors --------------------------------------------------------------------------------------


class Image(Msg):
    """A camera frame. Only mono8 (one byte per pixel, row-major, row 0 = top of the image)."""

    header: Header
    width: int = Field(gt=0, le=8192, description="pixels")
    height: int = Field(gt=0, le=8192, description="pixels")
    encoding: Literal["mono8"] = "mono8"
    data: bytes = Field(description="width*height bytes, row-major, top row first")

    @model_validator(mode="after")
    def _check_size(self) -> Image:
        if len(self.data) != self.width * self.height:
            raise ValueError(
                f"data: length {len(self.data)} does not match width*height = {self.width * self.height}"
            )
        return self


DistortionModel = Literal["plumb_bob", "rational_polynomial", "equidistant"]
# Coefficients per lens model, named and ordered as ROS' sensor_msgs/CameraInfo and OpenCV take
# them: plumb_bob = k1, k2, p1, p2[, k3] (cv2.projectPoints), rational_polynomial = k1, k2, p1, p2,
# k3, k4, k5, k6 (the same with a rational radial term), equidistant = k1, k2, k3, k4 of the
# fisheye angle theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8) (cv2.fisheye). An empty list
# means no distortion with any model.
DISTORTION_COEFFS: dict[str, tuple[int, ...]] = {
    "plumb_bob": (4, 5), "rational_polynomial": (8,), "equidistant": (4,)}


class CameraInfo(Msg):
    """Intrinsics (OpenCV pixel-centre convention), the lens distortion and the camera mount on the
    body. Pixels on the wire (images, tag corners) are RAW: as the distorted lens saw them; the
    controller undistorts the points it uses."""

    header: Header
    width: int = Field(gt=0, description="pixels")
    height: int = Field(gt=0, description="pixels")
    fx: Positive = Field(description="focal length, pixels")
    fy: Positive = Field(description="focal length, pixels")
    cx: Finite = Field(description="principal point column, pixels")
    cy: Finite = Field(description="principal point row, pixels")
    distortion_model: DistortionModel = Field(default="plumb_bob", description=(
        "lens model as ROS/OpenCV name it: plumb_bob, rational_polynomial or equidistant (fisheye)"))
    distortion: list[Finite] = Field(default_factory=lambda: [0.0] * 5, max_length=14, description=(
        "the model's coefficients: plumb_bob k1, k2, p1, p2[, k3]; rational_polynomial k1, k2, p1, "
        "p2, k3..k6; equidistant k1..k4; empty or zeros = none"))
    mount: Pose = Field(description="pose of the camera optical frame in the body (FLU) frame")
    rate_hz: Positive = Field(default=30.0, description="nominal frame rate, Hz")

    @model_validator(mode="after")
    def _coefficient_count(self) -> CameraInfo:
        counts = DISTORTION_COEFFS[self.distortion_model]
        n = len(self.distortion)
        if n and n not in counts:
            raise ValueError(f"distortion model {self.distortion_model} takes "
                             f"{' or '.join(map(str, counts))} coefficients, got {n}")
        return self


class Imu(Msg):
    """Attitude and rates of the body. ``header.stamp`` is sim time; one sample is published at
    every camera frame's exact stamp."""

    header: Header
    orientation: Quaternion = Field(description="body (FLU) -> world rotation")
    angular_velocity: Vector3 = Field(description="body rates in the body frame, rad/s")
    linear_acceleration: Vector3 = Field(default_factory=Vector3,
                                         description="specific force in the body frame, m/s^2")


class State(Msg):
    """Ground truth from the simulator. For tests, recorders and plots only: no service steers by it."""

    header: Header
    body: Pose = Field(description="body (FLU) pose in the world frame")
    linear_velocity: Vector3 = Field(description="body velocity in the world frame, m/s")
    angular_velocity: Vector3 = Field(description="body rates in the body frame, rad/s")
    camera: Pose = Field(description="camera optical-frame pose in the world frame")


# -- detector -------------------------------------------------------------------------------------


class TagDetection(Msg):
    """One detected AprilTag.

    ``corners`` are in pixels, in the order of the printed tag's own image: top-left, top-right,
    bottom-right, bottom-left (clockwise on screen when the tag is seen from the front), with
    "top" the top of the tag's official image. OpenCV pixel-centre convention.
    """

    id: int = Field(ge=0, description="AprilTag id")
    family: TagFamily = Field(default="36h11", description="AprilTag family")
    corners: list[Point2] = Field(min_length=4, max_length=4, description="TL, TR, BR, BL, pixels")
    center: Point2 = Field(description="tag centre (homography image of the tag centre), pixels")
    decision_margin: NonNeg = Field(default=0.0, description="detector confidence, larger is better")
    hamming: int = Field(default=0, ge=0, description="corrected bit errors")


class TagDetections(Msg):
    """Published for EVERY processed camera frame, with an empty list when no tag is seen."""

    header: Header = Field(description="the camera frame's header (stamp and seq)")
    detections: list[TagDetection] = Field(default_factory=list, max_length=1024,
                                           description="every tag found in the frame")
    processing_time_ms: NonNeg = Field(default=0.0, description="wall time of the detection, ms")
    image_width: int = Field(default=0, ge=0, description="pixels")
    image_height: int = Field(default=0, ge=0, description="pixels")
    skipped_frames: int = Field(default=0, ge=0, description="frames dropped (latest-only) so far")


# -- commands -------------------------------------------------------------------------------------


class Twist(Msg):
    """Velocity command on ``cmd_vel``, m/s and rad/s, FLU axes (x forward, y left, z up) of the
    frame named by ``header.frame_id``: ``body`` (the body itself, tilt included) or ``heading``
    (gravity-aligned, rotated by the body's yaw only: what a levelled law commands and the sim's
    and hector's velocity loops take). ``header.stamp``/``header.seq`` are those of the camera
    frame the command answers."""

    header: Header
    linear: Vector3 = Field(default_factory=Vector3, description="m/s, FLU of header.frame_id")
    angular: Vector3 = Field(default_factory=Vector3,
                             description="rad/s, FLU of header.frame_id (only z is used)")
    commander: Name = Field(default="", description=(
        "id of the sender: the commander id of the controller that holds the vehicle's lease "
        "(command/lease); the robot takes commands from that one commander only"))
    nonce: int = Field(default=0, ge=0, description=(
        "the commander's message counter under its lease, strictly increasing: a replayed or "
        "reordered command (nonce not above the last accepted one) is rejected"))
    mac: Annotated[str, Field(max_length=64)] = Field(default="", description=(
        "hex HMAC-SHA256 under the lease's secret of this Twist's encoding with mac empty (contents, "
        "commander, nonce): only the holder of the lease can make it"))


# -- action: goal / feedback / result -------------------------------------------------------------

GoalStatus = Literal["SUCCEEDED", "ABORTED", "PREEMPTED", "CANCELED", "REJECTED"]
# HOLDING: tag lost briefly, zero command (lost_hold); HOLD: station keeping after a goal with
# Goal.hold succeeded (servoing on, the goal already has its result)
Phase = Literal["IDLE", "ACQUIRING", "SERVOING", "HOLDING", "SEARCHING", "CONVERGED", "HOLD"]
FEATURE_NAMES = ("xn", "yn", "an", "theta")
"""The ``moments`` feature set's names (the default set, and the layout of old recordings)."""
FEATURE_UNITS = ("m", "m", "m", "rad")


class Features(Msg):
    """The ``moments`` features s = (xn, yn, an, theta) (thesis 4.2): normalized centroid (m),
    normalized area (m) and tag yaw in the image (rad). :class:`Feedback` carried these until it
    became generic (named lists); they still decode there (upgraded) and build one in Python."""

    xn: Finite = 0.0
    yn: Finite = 0.0
    an: Finite = 0.0
    theta: Finite = 0.0

    def as_list(self) -> list[float]:
        return [self.xn, self.yn, self.an, self.theta]


class Goal(Msg):
    """Desired pose of the tag relative to the camera (ViSP's cdMo): ``pose`` is the pose of the
    tag frame {O} (x right of the printed tag, y toward its bottom, z into the ground) in the
    camera optical frame {C}. Position (0, 0, 1) with identity orientation = hover 1 m above the
    tag, image-up along the tag's top."""

    tag_id: int = Field(description="AprilTag id (the server checks the family's range, with a reason)")
    tag_family: TagFamily = Field(default="36h11", description="AprilTag family name")
    pose: Pose = Field(description="desired pose of the tag frame in the camera optical frame (cdMo)")
    tag_size: float | None = Field(default=None, description="black-square edge, m; default from params")
    tolerance_translation: float | None = Field(default=None, description="feature error norm, m")
    tolerance_rotation: float | None = Field(default=None, description="yaw error, rad")
    timeout_s: float | None = Field(default=None, description="abort after this many sim seconds")
    features: Name = Field(default="moments", description=(
        "visual feature set to servo on: 'moments' (the thesis' xn, yn, an, theta) or 'points' "
        "(the four corners, textbook IBVS); validated by the server against its registry"))
    hold: bool = Field(default=False, description=(
        "station keeping: after SUCCEEDED (the result ends the stream) keep servoing at the goal, "
        "feedback phase HOLD on servo/feedback, until servo/cancel or a new goal"))


class GoalAccepted(Msg):
    goal_id: Name = Field(description="server-assigned id of the accepted goal")
    stamp: NonNeg = Field(default=0.0, description="sim time of acceptance, s")
    stale_timeout_s: NonNeg = Field(default=0.0, description=(
        "WALL s the goal survives without input (the server's stale_timeout): a client rides out "
        "a bus outage this long before it reports the server lost (0 = unknown)"))


class GoalRejected(Msg):
    """Payload of the error reply that rejects a goal."""

    reason: Text


def _features_map(v: object) -> object:
    """A ``Features`` instance -> its name -> value map (the wire layout)."""
    return dict(zip(FEATURE_NAMES, v.as_list(), strict=True)) if isinstance(v, Features) else v


class Feedback(Msg):
    """One frame of a running goal. The features are generic: ``s``, ``s_star`` and ``error`` map
    each feature's name to its value in the goal's feature set's order, ``feature_units`` its unit
    (read them with :meth:`feature_rows`). For the default ``moments`` set these maps are exactly
    the old ``Features`` layout (xn, yn, an, theta), so old recordings decode unchanged."""

    goal_id: Name = Field(description="the goal this feedback belongs to")
    stamp: NonNeg = Field(description="sim time of the camera frame, s")
    seq: int = Field(default=0, ge=0, description="camera frame seq")
    phase: Phase = Field(description="what the servo is doing now")
    tag_visible: bool = Field(description="the requested tag was detected in this frame")
    feature_set: Name = Field(default="moments", description="the goal's feature set (Goal.features)")
    error: dict[Name, Finite] = Field(max_length=64, description=(
        "e = s - s_star per feature (thesis F3), name -> value in the set's order"))
    error_norm: NonNeg = Field(description=(
        "translation part |(e_xn, e_yn, e_an)| of the moment error of the same corners, m (the stop "
        "test's, whatever the feature set)"))
    error_rotation: NonNeg = Field(default=0.0, description=(
        "|e_theta| of the moment error, rad (the stop test's rotation part; old recordings: from "
        "error.theta)"))
    s: dict[Name, Finite] = Field(max_length=64, description="current features, name -> value")
    s_star: dict[Name, Finite] = Field(max_length=64, description="desired features, name -> value")
    feature_units: dict[Name, Name] = Field(
        default_factory=lambda: dict(zip(FEATURE_NAMES, FEATURE_UNITS, strict=True)), max_length=64,
        description="feature name -> unit ('1': dimensionless); default: the moment set's")
    command: Twist = Field(description="the cmd_vel sent for this frame (frame in its header)")
    s_star_corners: list[Point2] = Field(default_factory=list, max_length=4, description=(
        "where the tag's corners will be at the goal (TL, TR, BR, BL, pixels): the projection "
        "of the goal pose that defines s_star, for overlays"))

    @model_validator(mode="before")
    @classmethod
    def _upgrade(cls, data: object) -> object:
        """``Features`` instances (Python callers) -> maps; no ``error_rotation`` (recordings
        before it existed) -> |error.theta|."""
        if not isinstance(data, dict):
            return data
        out = dict(data)
        for k in ("error", "s", "s_star"):
            if k in out:
                out[k] = _features_map(out[k])
        err = out.get("error")
        if "error_rotation" not in out and isinstance(err, dict):
            th = err.get("theta")
            if isinstance(th, int | float) and not isinstance(th, bool) and math.isfinite(th):
                out["error_rotation"] = abs(float(th))
        return out

    @model_validator(mode="after")
    def _rows_match(self) -> Feedback:
        names = list(self.error)
        for k in ("s", "s_star", "feature_units"):
            if list(getattr(self, k)) != names:
                raise ValueError(f"{k}: features {list(getattr(self, k))} do not match error's {names}")
        return self

    @property
    def feature_names(self) -> list[str]:
        return list(self.error)

    def feature_rows(self) -> list[tuple[str, str, float, float, float]]:
        """(name, unit, s, s_star, e) per visual feature, in the feature set's order.

        Clients (CLI, view, Foxglove, plots) read features through this, never by position, so a
        new feature set changes no client."""
        return [(n, self.feature_units[n], self.s[n], self.s_star[n], e) for n, e in self.error.items()]


class Result(Msg):
    goal_id: Name = Field(description="the goal this result ends")
    status: GoalStatus = Field(description="how the goal ended")
    final_error: NonNeg = Field(default=0.0, description="translation error norm at the end, m")
    final_error_rotation: NonNeg = Field(default=0.0, description="|yaw error| at the end, rad")
    message: Text = Field(default="", description="human-readable reason or summary")
    duration_s: NonNeg = Field(default=0.0, description="sim seconds from acceptance to the end")
    iterations: int = Field(default=0, ge=0, description="control iterations (frames) served")
    feature_set: Name = Field(default="", description="the goal's feature set ('' when unknown)")


class GoalReply(Msg):
    """One reply on the ``servo/goal`` stream: exactly one of the three bodies is set, named by
    ``type``. The stream is: ``accepted``, then ``feedback`` replies, then exactly one ``result``.
    A rejection is an error reply carrying :class:`ErrorReply` instead."""

    type: Literal["accepted", "feedback", "result"]
    accepted: GoalAccepted | None = None
    feedback: Feedback | None = None
    result: Result | None = None

    @model_validator(mode="after")
    def _one_body(self) -> GoalReply:
        bodies = {"accepted": self.accepted, "feedback": self.feedback, "result": self.result}
        if bodies[self.type] is None or sum(b is not None for b in bodies.values()) != 1:
            raise ValueError(f"{self.type}: exactly the '{self.type}' body must be set")
        return self


class CancelRequest(Msg):
    goal_id: Name | None = Field(default=None, description="goal to cancel; None = the active one")


class CancelResponse(Msg):
    ok: bool = Field(description="a goal was canceled")
    goal_id: Name | None = Field(default=None, description="the canceled (or active) goal")
    message: Text = Field(default="", description="why not, when ok is false")


class StatusRequest(Msg):
    goal_id: Name | None = Field(default=None, description=(
        "also report this goal's result in ServoStatus.goal_result when it has ended"))


class ServoStatus(Msg):
    active: bool = Field(description="a goal is running")
    goal_id: Name | None = Field(default=None, description="the active goal")
    goal: Goal | None = Field(default=None, description="the active goal's request")
    phase: Phase = Field(default="IDLE", description="phase of the active goal")
    last_feedback: Feedback | None = Field(default=None, description="latest feedback")
    last_result: Result | None = Field(default=None, description="result of the latest finished goal")
    goal_result: Result | None = Field(default=None, description=(
        "result of the goal named in the request, when it has ended (the server keeps the recent ones)"))


ParamKey = Annotated[str, Field(max_length=KEY_MAX)]
ParamValue = (bool | int | float | Annotated[str, Field(max_length=KEY_MAX)]
              | Annotated[list[Finite], Field(max_length=64)]
              | Annotated[dict[Name, float], Field(max_length=1024)])


class ParamsRequest(Msg):
    """``set`` empty = read. Otherwise the keys are validated and applied between frames."""

    set: dict[ParamKey, ParamValue] = Field(default_factory=dict, max_length=256,
                                            description="parameter name -> new value")
    requester: Name = Field(default="", description=(
        "who asks (e.g. 'ibvs params set@host:pid'): logged by the server with every change"))
    describe: bool = Field(default=False, description=(
        "a read that also returns every parameter's descriptor (type, description, range)"))


class ParamDescriptor(Msg):
    """What a parameter is and which values the server accepts (ROS' ParameterDescriptor)."""

    type: Literal["float", "int", "bool", "str", "sizes"] = Field(description="the value's kind")
    description: Text = Field(default="", description="meaning, with the unit")
    min: Finite | None = Field(default=None, description="lowest accepted value (number kinds)")
    min_open: bool = Field(default=False, description="min itself is not accepted")
    max: Finite | None = Field(default=None, description=(
        "highest accepted value: the robot's limit (robot/info) where it is lower"))
    choices: list[Name] = Field(default_factory=list, max_length=64, description="accepted strings")


class ParamsResponse(Msg):
    ok: bool = Field(description="the request was applied (all keys valid)")
    params: dict[ParamKey, ParamValue] = Field(default_factory=dict, max_length=256,
                                               description="all parameters now")
    message: Text = Field(default="", description="rejection reason when ok is false")
    descriptors: dict[ParamKey, ParamDescriptor] = Field(default_factory=dict, max_length=256, description=(
        "name -> descriptor, for a read with describe (empty otherwise)"))


# -- simulator services ---------------------------------------------------------------------------


class ResetRequest(Msg):
    """Put the robot at a body pose in the world frame, at rest."""

    x: Finite = Field(description="m, world")
    y: Finite = Field(description="m, world")
    z: Finite = Field(description="m, world (above ground)")
    yaw: Finite = Field(default=0.0, description="rad, about world z")
    paused: bool = Field(default=False, description=(
        "lockstep only: hold the clock after the reset (no frame published) until sim/resume, so "
        "that a client can send its goal first and the flight is reproducible bit for bit"))


class ResumeRequest(Msg):
    """Request of ``sim/resume``: publish the held frame of a paused reset and go on."""


class ResetResponse(Msg):
    ok: bool = Field(description="the robot was reset")
    message: Text = Field(default="", description="rejection reason when ok is false")
    stamp: NonNeg = Field(default=0.0, description="sim time after the reset, s")
    episode: int = Field(default=0, ge=0, description="episode counter, +1 per reset")


class WorldRequest(Msg):
    pass


class CameraInfoRequest(Msg):
    """Empty request of the ``camera/info`` queryable (late joiners get the intrinsics)."""


class TagInfo(Msg):
    id: int = Field(ge=0)
    family: TagFamily = "36h11"
    size: Positive = Field(description="black-square edge, m")
    position: Vector3 = Field(description="tag centre in the world frame, m")
    yaw: Finite = Field(description="rad about world z; 0 = top of the print toward world +x")


class WorldInfo(Msg):
    tags: list[TagInfo] = Field(default_factory=list, max_length=4096)


class LeaseRequest(Msg):
    """Query of ``command/lease`` (ask for command of the vehicle, renew, release) and of
    ``command/takeover`` (take command from the holder: a separate key the access list restricts)."""

    commander: Name = Field(description="the asker's commander id (commander/<id> is its token)")
    action: Literal["acquire", "renew", "release"] = Field(default="acquire", description=(
        "acquire: granted when no controller holds the lease; renew / release: by the holder, "
        "proven by mac"))
    counter: int = Field(default=0, ge=0, description="renew/release: strictly increasing, against replays")
    mac: Annotated[str, Field(max_length=64)] = Field(default="", description=(
        "renew/release: hex HMAC-SHA256 under the lease's secret of '<action>|<commander>|<counter>'"))


class LeaseGrant(Msg):
    """Reply of ``command/lease`` and ``command/takeover``. A query's reply reaches the asker only,
    so the secret stays between the vehicle and the controller it granted command to."""

    granted: bool = Field(description="True: the asker holds the lease (its cmd_vel are obeyed)")
    holder: Name = Field(default="", description="the commander id that holds the lease ('' when none)")
    secret: Annotated[str, Field(max_length=64)] = Field(default="", description=(
        "acquire/takeover granted: the lease's random key (32 bytes, hex) for the MACs; empty otherwise"))
    lease_s: NonNeg = Field(default=0.0, description=(
        "wall s: a lease not renewed (nor used by a valid cmd_vel) for this long may be granted to another"))
    reason: Text = Field(default="", description="why not granted, or what happened")


class RobotInfoRequest(Msg):
    """Empty request of the ``robot/info`` queryable."""


Capability = Literal["state", "reset", "world", "lockstep"]
Clock = Literal["sim", "monotonic", "wall"]
MAX_COMMAND_LATENCY_S = 1.0  # RobotInfo.command_latency_s: a driver's --command-latency takes its bound


class RobotInfo(Msg):
    """What the vehicle is and can do safely: served and published by whatever drives it (the sim,
    or a real vehicle's driver) on ``robot/info`` (docs/robot.md). The controller caps its speed
    parameters by it: no ``servo/params`` set can pass these limits, and the vehicle rejects
    commands beyond them."""

    name: Name = Field(default="", description="platform name")
    max_speed: Positive = Field(description="norm of the linear velocity command, m/s (body FLU)")
    max_yaw_rate: Positive = Field(description="|yaw rate command|, rad/s")
    kind: Name = Field(default="", description=(
        "the driver's kind: 'sim', 'mavlink', 'ros2', ... (which implementation of the contract)"))
    clock: Clock = Field(default="monotonic", description=(
        "the clock of every header.stamp of this robot: 'sim' (simulation time), 'monotonic' (the "
        "companion computer's CLOCK_MONOTONIC) or 'wall' (its CLOCK_REALTIME), seconds"))
    provides: list[Capability] = Field(default_factory=list, max_length=8, description=(
        "optional parts of the contract this robot offers: 'state' (ground truth), 'reset' "
        "(sim/reset), 'world' (sim/world), 'lockstep' (one frame per answered command); a robot "
        "that says nothing offers none"))
    watchdog_s: Positive = Field(default=0.5, description=(
        "the vehicle stops (hovers) when no valid cmd_vel came for this long, seconds of its clock"))
    command_latency_s: NonNeg = Field(default=0.0, le=MAX_COMMAND_LATENCY_S, description=(
        "how long after a frame's capture its command starts to act, seconds (a lockstep sim's "
        "--latency; a real vehicle's known camera-to-actuation delay; 0: none or not known). The "
        "controller's stop test extrapolates the motion this much farther (success/coast_s)"))
    not_ready: Text = Field(default="", description=(
        "why the vehicle cannot fly a goal now ('' when it can; a sim always can): e.g. an autopilot "
        "not armed or not in offboard/guided mode. The controller rejects goals, and aborts the "
        "active one, while it is set"))


VehicleAction = Literal["status", "arm", "disarm", "offboard", "guided", "land"]


class VehicleCommandRequest(Msg):
    """Request of ``vehicle/command``: an explicit operator command to an autopilot driver
    (docs/mavlink.md, "Safety"). The driver never arms or changes mode by itself."""

    action: VehicleAction = Field(default="status", description=(
        "'status' (no change), 'arm', 'disarm', 'offboard' (PX4), 'guided' (ArduPilot), 'land'"))
    requester: Name = Field(default="", description="who asks (TOOL@HOST:PID), for the driver's log")


class VehicleStatus(Msg):
    """What an autopilot driver knows of its link and vehicle (``vehicle/command`` replies,
    ``ibvs vehicle status``)."""

    connected: bool = Field(default=False, description="a heartbeat came within the heartbeat timeout")
    heartbeat_age_s: NonNeg | None = Field(default=None, description="wall s since the last heartbeat")
    autopilot: Name = Field(default="", description="'px4', 'ardupilot' or the MAV_AUTOPILOT number")
    system_id: int = Field(default=0, ge=0, le=255, description="the vehicle's MAVLink system id")
    mode: Name = Field(default="", description="flight mode, e.g. 'OFFBOARD', 'POSCTL', 'AUTO.LOITER'")
    armed: bool = False
    position_ok: bool = Field(default=False, description="a local position estimate arrives")
    setpoint_hz: NonNeg = Field(default=0.0, description="setpoints sent per s, last second")
    received: int = Field(default=0, ge=0, description="MAVLink messages from the vehicle")
    drops: int = Field(default=0, ge=0, description="messages lost on the link (sequence gaps)")
    foreign: int = Field(default=0, ge=0, description="messages from other systems, ignored")
    bad: int = Field(default=0, ge=0, description="bytes or packets that failed to parse, ignored")
    not_ready: Text = Field(default="", description="why a goal would be rejected now ('' = ready)")


class VehicleCommandReply(Msg):
    ok: bool
    message: Text = ""
    status: VehicleStatus = Field(default_factory=VehicleStatus)


class DiagnosticsRequest(Msg):
    pass


class ChannelStats(Msg):
    """Counters of one subscriber, queryable or publisher of a service."""

    key: Annotated[str, Field(max_length=KEY_MAX)] = Field(description="key expression")
    kind: Literal["sub", "serve", "pub"] = Field(description="what the service does on it")
    received: int = Field(default=0, ge=0, description="valid messages / requests handled")
    malformed: int = Field(default=0, ge=0, description="undecodable payloads, counted and dropped")
    dropped: int = Field(default=0, ge=0, description="valid messages overwritten before being read")
    busy: int = Field(default=0, ge=0, description=(
        "queries answered at once with a 'busy' error reply because the service's inbox was full"))
    shm: int = Field(default=0, ge=0, description=(
        "messages that travelled in a shared-memory buffer (received, or published that way)"))


class Diagnostics(Msg):
    """Reply of ``diag/<service>``: every channel's counters plus service-specific ones."""

    service: Name = Field(description="service name")
    uptime_s: NonNeg = Field(description="wall seconds since the service connected")
    channels: list[ChannelStats] = Field(default_factory=list, max_length=256, description="per-key counters")
    counters: dict[Name, float] = Field(default_factory=dict, max_length=256,
                                        description="service-specific counters")


class ErrorReply(Msg):
    """Payload of an error reply from any queryable."""

    reason: Text


def quat_norm(q: Quaternion) -> float:
    return math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)


ALL_MESSAGES: tuple[type[Msg], ...] = (
    Header, Vector3, Quaternion, Pose, Point2, Image, CameraInfo, Imu, State, TagDetection,
    TagDetections, Twist, Features, Goal, GoalAccepted, GoalRejected, Feedback, Result, GoalReply,
    CancelRequest, CancelResponse, StatusRequest, ServoStatus, ParamsRequest, ParamDescriptor, ParamsResponse,
    ResetRequest, ResumeRequest, ResetResponse, WorldRequest, TagInfo, WorldInfo, ErrorReply,
    DiagnosticsRequest, ChannelStats, Diagnostics, CameraInfoRequest, RobotInfoRequest, RobotInfo,
    LeaseRequest, LeaseGrant,
    VehicleCommandRequest, VehicleStatus, VehicleCommandReply,
)
