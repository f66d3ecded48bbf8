"""Controller parameters: the thesis' ``params.yaml`` (listing 5.5) keys, plus ours.

Sources, later wins: the built-in defaults below < a profile or ``--params FILE`` (flat YAML,
keys exactly as listed here, the thesis' slashes kept) < environment variables
``IBVS_CTRL_<KEY>`` (key upper-cased, '/' -> '_', e.g. ``IBVS_CTRL_K_P=1.0``,
``IBVS_CTRL_LAMBDA_ZERO=1.5``; values parsed as YAML scalars) < runtime ``servo/params`` sets.

Every value is validated (type and range) and unknown keys are rejected with the reason.

Clocks: every ``*_timeout``/``lost_hold`` is SIMULATION seconds (frame stamps), except
``stale_zero_s`` and ``stale_timeout`` which are WALL seconds (the input watchdog must work when
the sim clock itself stopped).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from schemas import ParamDescriptor, clip

from . import laws

if TYPE_CHECKING:
    from .law_parts import Gains

log = logging.getLogger("ibvs.controller")

PROFILES_DIR = Path(__file__).resolve().parent / "profiles"
ENV_PREFIX = "IBVS_CTRL_"


class ParamError(ValueError):
    """A parameter file, environment variable or runtime set was rejected; the text says why."""


@dataclass(frozen=True)
class Spec:
    kind: str  # "float", "int", "bool", "str", "sizes"
    default: Any
    help: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] = ()
    choices_of: Any = None  # () -> names, for choices known only at run time (registries)

    def allowed(self) -> tuple[str, ...]:
        return tuple(self.choices_of()) if self.choices_of is not None else self.choices


def _f(default: float, help: str, lo: float | None = None, hi: float | None = None,
       lo_open: bool = False) -> Spec:
    return Spec("float", default, help, lo, hi, lo_open)


# The core parameters. A control law declares its own (``cls.params``, e.g. the visp law's
# ``interaction``): :func:`specs` merges them in, so a plug-in law needs no edit here.
_SPECS: dict[str, Spec] = {
    # -- thesis listing 5.5 -----------------------------------------------------------------------
    "depth": _f(1.0, "thesis' default depth, m: accepted for the listing and NOT used: Z* comes from "
                "the goal pose, and the interaction matrices take the current depth from the tag's "
                "known size and the desired one from the goal", 0.0, 100.0, True),
    "use_adapt_lambda": Spec("bool", True, "adaptive gain (ViSP vpAdaptiveGain) instead of lambda/lambda"),
    "lambda/lambda": _f(1.0, "constant visual gain when use_adapt_lambda is false, 1/s", 0.0, 100.0, True),
    "lambda/zero": _f(1.2, "adaptive gain at zero error (l0)", 0.0, 100.0, True),
    "lambda/inf": _f(0.4, "adaptive gain for large errors (linf)", 0.0, 100.0, True),
    "lambda/slope": _f(5.0, "slope of the adaptive gain at zero error (l0')", 0.0, 1000.0),
    "lambda/w": _f(0.25, "yaw gain: wz = lambda/w * e_theta, 1/s", 0.0, 100.0, True),
    "tol/error/translation": _f(1e-5, "success: |(e_xn, e_yn, e_an)| below this, m", 0.0, 1.0, True),
    "tol/error/rotation": _f(5e-3, "success: |e_theta| below this, rad", 0.0, 1.0, True),
    "rate": _f(20.0, "control law rate cap, Hz of SIM time (every frame is still answered; between "
               "updates the last command is repeated); the mean update rate equals it when the camera "
               "is faster", 0.1, 1000.0),
    "k/p": _f(0.8, "PID proportional gain (times lambda)", 0.0, 100.0),
    "k/i": _f(0.005, "PID integral gain (times lambda), 1/s", 0.0, 100.0),
    "k/d": _f(0.001, "PID derivative gain (times lambda), s", 0.0, 100.0),
    # -- ours -------------------------------------------------------------------------------------
    "law": Spec("str", "thesis", "control law (listed in services/controller/laws.py or a plug-in), "
                "applied from the next goal: 'thesis' (L' = -I4, per-axis PID, moments only) or 'visp' "
                "(ViSP's v = -lambda (L cVe eJe)^+ e on vx, vy, vz, wz, any feature set)",
                choices_of=laws.law_names),
    "k/i_max": _f(0.05, "anti-windup: bound on |k/i * integral|, m", 0.0, 10.0),
    "k/i_zone": _f(0.02, "anti-windup: integrate only while |e| <= this, m", 0.0, 100.0),
    "k/i_delay": _f(0.0, "anti-windup: integrate only after |e| stayed within k/i_zone this long, s",
                    0.0, 1e3),
    "lambda/w_i": _f(0.0, "yaw integral gain, 1/s^2", 0.0, 100.0),
    "lambda/w_d": _f(0.0, "yaw derivative gain", 0.0, 100.0),
    "v_max": _f(0.2, "linear speed cap, m/s (vector scaled)", 0.0, 10.0, True),
    "w_max": _f(0.2, "yaw rate cap, rad/s", 0.0, 10.0, True),
    "tag_size": _f(0.2, "black-square edge of every tag, m (goal.tag_size overrides)", 0.0, 10.0, True),
    "tag_sizes": Spec("sizes", {}, "per-id sizes, m: {\"18\": 0.2}; overrides tag_size"),
    "attitude_compensation": Spec("bool", True, "rotate points onto a virtual level camera by the "
                                  "IMU roll/pitch at the frame's stamp"),
    "cmd_frame": Spec("str", "heading", "with attitude compensation, the frame of the linear command: "
                      "'heading' (gravity-aligned, body yaw only: what the sim's and hector's velocity "
                      "loops take) or 'body' (rotated into the tilted body frame by R_tilt^T)",
                      choices=("body", "heading")),
    "imu_wait_s": _f(0.02, "WALL s to wait for the IMU sample of a frame's stamp before using the "
                     "nearest one", 0.0, 1.0),
    "imu_max_age": _f(0.05, "SIM s: an IMU sample further than this from the frame is not used",
                      0.0, 10.0),
    "success_frames": Spec("int", 1, "success: the tolerances hold for the MEAN error over this many "
                           "consecutive frames with the tag in view (1 = the thesis' instantaneous test)",
                           1, 10000),
    "success/depth_exponent": _f(0.0, "success: the translation tolerance is multiplied by "
                                 "max(1, Z*/1 m)^this (an's resolution falls as Z^2)", 0.0, 3.0),
    "success/coast_s": _f(0.0, "success: at rest, not crossing the goal: the error extrapolated this long "
                          "past the window at its slope (where the camera stops on zero commands: about "
                          "the vehicle's velocity time constant), s, within the tolerance too; needs "
                          "success_frames >= 2 (0 = off, the thesis' test)", 0.0, 10.0),
    "success/coast_patience_s": _f(6.0, "success/coast_s: this many SIM s after the window test first held, "
                                   "its next pass succeeds even if not at rest (gusts: never at rest; the "
                                   "message says NOT at rest)", 0.0, 1e6),
    "success/max_factor": _f(4.0, "success with success_frames > 1: every frame of the window within "
                             "this many times the tolerances (0 = no bound)", 0.0, 1e6),
    "goal_timeout": _f(120.0, "SIM s, used when the goal gives no timeout_s", 0.0, 1e6, True),
    "acquire_timeout": _f(5.0, "SIM s without ever seeing the tag after acceptance -> ABORTED",
                          0.0, 1e6, True),
    "lost_hold": _f(0.5, "SIM s: tag missing this long while servoing -> SEARCHING (hold before)",
                    0.0, 1e6),
    "lost_timeout": _f(10.0, "SIM s: tag missing this long -> ABORTED 'target lost'", 0.0, 1e6, True),
    "search/speed": _f(0.1, "SEARCHING: horizontal speed back toward the last-seen tag, m/s", 0.0, 10.0),
    "search/climb": _f(0.05, "SEARCHING: climb rate, m/s", 0.0, 10.0),
    "search/max_climb": _f(1.0, "SEARCHING: climb at most this much, m", 0.0, 100.0),
    "stale_zero_s": _f(0.3, "WALL s without tags -> zero cmd_vel on a timer", 0.01, 60.0),
    "stale_timeout": _f(5.0, "WALL s without tags while a goal runs -> ABORTED", 0.0, 1e6, True),
    "feedback_rate": _f(30.0, "max Feedback replies per WALL second on the goal stream (0 = all)",
                        0.0, 1e4),
    "image_margin_px": _f(5.0, "goal validation: desired tag corners this far inside the image, px",
                          0.0, 1000.0),
    "min_depth": _f(0.3, "goal validation: min desired depth, m", 0.0, 100.0, True),
    "max_depth": _f(10.0, "goal validation: max desired depth, m", 0.0, 1000.0, True),
    "max_goal_tilt_deg": _f(2.0, "goal validation: max tilt of the tag plane to the image plane, deg",
                            0.0, 90.0),
}

# Ceilings from the robot's description (RobotInfo on robot/info): parameter -> RobotInfo field.
# No parameter file, environment variable or servo/params set can pass them; values above are
# clamped when the description arrives (the platform's limit wins).
CEILINGS = {"v_max": "max_speed", "search/speed": "max_speed", "search/climb": "max_speed",
            "w_max": "max_yaw_rate"}


THESIS_KEYS = ("depth", "use_adapt_lambda", "lambda/lambda", "lambda/zero", "lambda/inf", "lambda/slope",
               "lambda/w", "tol/error/translation", "tol/error/rotation", "rate", "k/p", "k/i", "k/d")


def env_name(key: str) -> str:
    return ENV_PREFIX + key.upper().replace("/", "_")


def core_spec(key: str) -> Spec:
    """A core parameter's spec (no law loaded: what :mod:`law_parts` reads its defaults from)."""
    return _SPECS[key]


_merged: tuple[int, dict[str, Spec]] | None = None  # (laws registry version, specs)


def specs() -> dict[str, Spec]:
    """Every parameter: the core ones, then each control law's own (loaded on first call)."""
    global _merged
    law_specs = laws.law_params()  # loads every law once; later calls hit the registry's cache
    if _merged is not None and _merged[0] == laws.LAWS.version:
        return _merged[1]
    merged = dict(_SPECS)
    for key, spec in law_specs.items():
        if key in _SPECS:  # a plug-in's mistake: the core spec stays
            log.error("a control law redeclares the core parameter %r: ignored", key)
            continue
        merged[key] = spec
    names = {env_name(k) for k in merged}
    assert len(names) == len(merged), "two parameter keys map to one environment variable"
    _merged = (laws.LAWS.version, merged)
    return merged


def __getattr__(name: str) -> Any:
    # ``params.SPECS``: every parameter, the laws' included (merged when first asked for, so that
    # this module never imports a law at import time)
    if name == "SPECS":
        return specs()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _check(key: str, value: Any) -> Any:
    """The value converted to the key's type, or ParamError saying why."""
    all_specs = specs()
    spec = all_specs.get(key)
    if spec is None:
        raise ParamError(f"unknown parameter {key!r} (known: {', '.join(sorted(all_specs))})")
    k = spec.kind
    if k == "bool":
        if not isinstance(value, bool):
            raise ParamError(f"{key}: expected true or false, got {value!r}")
        return value
    if k == "str":
        allowed = spec.allowed()
        if not isinstance(value, str) or (allowed and value not in allowed):
            raise ParamError(f"{key}: expected one of {', '.join(allowed)}, got {value!r}")
        return value
    if k == "sizes":
        if not isinstance(value, Mapping):
            raise ParamError(f"{key}: expected a mapping tag id -> size in m, got {value!r}")
        out: dict[str, float] = {}
        for tid, size in value.items():
            try:
                tid_i = int(tid)
            except (TypeError, ValueError):
                raise ParamError(f"{key}: tag id {tid!r} is not an integer") from None
            if tid_i < 0:
                raise ParamError(f"{key}: tag id {tid_i} is negative")
            if isinstance(size, bool) or not isinstance(size, int | float) or not math.isfinite(size) \
                    or size <= 0:
                raise ParamError(f"{key}: size of tag {tid_i} must be a positive number of m, got {size!r}")
            out[str(tid_i)] = float(size)
        return out
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParamError(f"{key}: expected a number, got {value!r}")
    if k == "int" and (not float(value).is_integer()):
        raise ParamError(f"{key}: expected an integer, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParamError(f"{key}: must be finite, got {value!r}")
    if spec.lo is not None and (v < spec.lo or (spec.lo_open and v == spec.lo)):
        op = ">" if spec.lo_open else ">="
        raise ParamError(f"{key}: {value!r} is out of range (must be {op} {spec.lo})")
    if spec.hi is not None and v > spec.hi:
        raise ParamError(f"{key}: {value!r} is out of range (must be <= {spec.hi})")
    return int(v) if k == "int" else v


def _cross_check(values: Mapping[str, Any]) -> None:
    if values["lambda/inf"] > values["lambda/zero"]:
        raise ParamError(f"lambda/inf ({values['lambda/inf']}) must not exceed lambda/zero "
                         f"({values['lambda/zero']})")
    if values["min_depth"] >= values["max_depth"]:
        raise ParamError("min_depth must be below max_depth")


def defaults() -> dict[str, Any]:
    return {k: (dict(s.default) if isinstance(s.default, dict) else s.default) for k, s in specs().items()}


def profile_names() -> list[str]:
    """The built-in profiles (``profiles/*.yaml``)."""
    return sorted(q.stem for q in PROFILES_DIR.glob("*.yaml"))


def profile_path(name: str) -> Path:
    """A built-in profile by name, or a profile YAML file (e.g. one ``ibvs tune`` wrote)."""
    if name.endswith((".yaml", ".yml")) or "/" in name:
        f = Path(name).expanduser()
        if not f.is_file():
            raise ParamError(f"profile file {name} does not exist")
        return f
    p = PROFILES_DIR / f"{name}.yaml"
    if not p.is_file():
        known = sorted(q.stem for q in PROFILES_DIR.glob("*.yaml"))
        raise ParamError(f"unknown profile {name!r} (known: {', '.join(known)})")
    return p


def load_file(path: str | Path) -> dict[str, Any]:
    """A flat YAML mapping of parameters, validated (not merged)."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ParamError(f"cannot read parameter file {path}: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ParamError(f"{path}: expected a mapping of parameters")
    out = {}
    for k, v in data.items():
        try:
            out[str(k)] = _check(str(k), v)
        except ParamError as exc:
            raise ParamError(f"{path}: {exc}") from None
    return out


def from_env(environ: Mapping[str, str] | None = None) -> dict[str, Any]:
    env = os.environ if environ is None else environ
    env_to_key = {env_name(k): k for k in specs()}
    out = {}
    for name, raw in env.items():
        if not name.startswith(ENV_PREFIX):
            continue
        key = env_to_key.get(name)
        if key is None:
            raise ParamError(f"environment variable {name}: no such controller parameter")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ParamError(f"{name}: cannot parse {raw!r}: {exc}") from None
        try:
            out[key] = _check(key, value)
        except ParamError as exc:
            raise ParamError(f"{name}: {exc}") from None
    return out


class Params:
    """The current parameters; :meth:`update` validates all keys first, then applies them all."""

    def __init__(self, values: Mapping[str, Any] | None = None,
                 ceilings: Mapping[str, float] | None = None) -> None:
        self.values: dict[str, Any] = defaults()
        self.ceilings: dict[str, float] = dict(ceilings or {})  # key -> max, from the robot
        if values:
            self.update(values)

    @classmethod
    def load(cls, path: str | Path | None = None, profile: str | None = "default",
             environ: Mapping[str, str] | None = None) -> Params:
        p = cls()
        src = Path(path) if path is not None else (profile_path(profile) if profile else None)
        if src is not None:
            p.update(load_file(src))
        p.update(from_env(environ))
        return p

    def update(self, changes: Mapping[str, Any]) -> dict[str, Any]:
        checked = {str(k): _check(str(k), v) for k, v in changes.items()}
        for k, v in checked.items():
            top = self.ceilings.get(k)
            if top is not None and v > top:
                raise ParamError(f"{k}: {v!r} exceeds the robot's limit {top:g} "
                                 f"({CEILINGS[k]} in robot/info)")
        merged = {**self.values, **checked}
        _cross_check(merged)
        self.values = merged
        return checked

    def apply_ceilings(self, limits: Mapping[str, float]) -> dict[str, tuple[float, float]]:
        """Cap by the robot's limits (RobotInfo field -> value): every parameter of
        :data:`CEILINGS` gets its ceiling, and values above it are clamped. Returns what was
        clamped: key -> (old, new)."""
        self.ceilings = {k: float(limits[f]) for k, f in CEILINGS.items() if f in limits}
        clamped = {}
        for k, top in self.ceilings.items():
            if self.values[k] > top:
                clamped[k] = (self.values[k], top)
                self.values[k] = top
        return clamped

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    def as_wire(self) -> dict[str, Any]:
        return dict(self.values)

    def descriptors(self) -> dict[str, ParamDescriptor]:
        """Every parameter's :class:`ParamDescriptor` for the wire: its spec, with the robot's
        ceiling as the max where that is lower."""
        out = {}
        for k, sp in specs().items():
            hi = sp.hi
            top = self.ceilings.get(k)
            if top is not None and (hi is None or top < hi):
                hi = top
            out[k] = ParamDescriptor(type=sp.kind, description=clip(sp.help), min=sp.lo, max=hi,  # type: ignore[arg-type]
                                     min_open=sp.lo_open, choices=list(sp.allowed()))
        return out

    def gains(self) -> Gains:
        from .law_parts import Gains  # the laws' floor: imported when asked, not at import

        return Gains.from_values(self.values)

    def tag_size(self, tag_id: int) -> float:
        return float(self.values["tag_sizes"].get(str(tag_id), self.values["tag_size"]))

