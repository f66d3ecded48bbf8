"""The sweep spec (YAML, docs/sweep.md) and its expansion into flights, each re-flyable from its seed.

A flight is (scenario seed, variant). Scenario seed ``s`` names explicit scenario ``s`` when
``s < len(scenarios)``, otherwise a random scenario drawn from ``random.Random(s)`` within the
spec's ranges: start pose, goal, tag, feature set and weather (camera noise, wind, gusts, sim seed).
Variant ``v`` is one combination of profile x controller parameters (a grid or seeded random
draws). Everything here is pure: the same spec and seed give the same flight on any machine.
"""

from __future__ import annotations

import itertools
import math
import random
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.task_cli.flight import Scenario

# Pinhole of the default camera (640x480, 100 deg horizontal fov: `ibvs sim --help`): fx = 320 / tan(50 deg).
FX_PX = 320 / math.tan(math.radians(50.0))
HALF_W, HALF_H = 320 / FX_PX, 240 / FX_PX  # normalized half-extent of the image


def tag_in_view(
    start: tuple[float, float, float, float], tag_xy: tuple[float, float], margin: float = 0.7
) -> bool:
    """The tag centre projects inside ``margin`` of the image from the start pose (level camera
    looking down, image-up = body forward)."""
    x, y, z, yaw_deg = start
    dx, dy = tag_xy[0] - x, tag_xy[1] - y
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    fwd, left = c * dx + s * dy, -s * dx + c * dy
    xn, yn = -left / z, -fwd / z
    return abs(xn) < margin * HALF_W and abs(yn) < margin * HALF_H


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")  # a misspelt key is an error, not silently ignored


Range = tuple[float, float]


class Weather(_Model):
    """Sim disturbances of one flight (`ibvs sim --noise/--wind/--gust/--seed`)."""

    noise: float = Field(0.0, ge=0.0, description="camera noise sigma, 0..1 gray")
    wind: tuple[float, float] = Field((0.0, 0.0), description="mean wind vx, vy, m/s, world")
    gust: float = Field(0.0, ge=0.0, description="gust sigma, m/s")
    seeds: int = Field(1, ge=1, le=1000, description="sim seeds drawn from 0..seeds-1 (each one stack)")

    def sim_args(self, sim_seed: int) -> list[str]:
        if self.noise == 0 and self.gust == 0 and self.wind == (0.0, 0.0):
            return []
        return [
            "--noise",
            f"{self.noise:g}",
            "--wind",
            f"{self.wind[0]:g},{self.wind[1]:g}",
            "--gust",
            f"{self.gust:g}",
            "--seed",
            str(sim_seed),
        ]


class ExplicitScenario(_Model):
    name: str
    start: tuple[float, float, float, float] = Field(description="x, y, z (m, world), yaw (deg)")
    tag: int = 0
    depth: float = Field(1.0, gt=0.0, description="goal: camera this far above the tag, m")
    x: float = 0.0
    y: float = 0.0
    yaw_deg: float = 0.0
    features: str = "moments"
    weather: Weather = Field(default_factory=Weather)
    sim_seed: int = 0

    @classmethod
    def of(cls, sc: Scenario) -> ExplicitScenario:
        """The spec entry of a flight's scenario (e.g. the thesis' cases in a held-back set)."""
        return cls(name=sc.name, start=sc.start, tag=sc.tag_id, depth=sc.depth, x=sc.x, y=sc.y,
                   yaw_deg=sc.yaw_deg)

    def scenario(self) -> Scenario:
        return Scenario(self.name, self.start, tag_id=self.tag, depth=self.depth, x=self.x, y=self.y,
                        yaw_deg=self.yaw_deg)


class RandomScenarios(_Model):
    count: int = Field(0, ge=0, le=1_000_000)
    first_seed: int = Field(1000, ge=0, description="scenario seeds first_seed .. first_seed+count-1")
    tags: list[int] = Field(default_factory=lambda: [0])
    altitude_m: Range = (0.8, 2.0)
    radius: Range = Field((0.0, 0.5), description="start distance from the tag, x altitude")
    yaw_deg: Range = (-180.0, 180.0)
    depth_m: Range = Field((0.6, 1.5), description="goal depth above the tag, m")
    offset_m: Range = Field((0.0, 0.2), description="goal's horizontal offset, m")
    goal_yaw_deg: Range = (-180.0, 180.0)
    features: list[str] = Field(default_factory=lambda: ["moments"])
    weather: list[Weather] = Field(default_factory=lambda: [Weather()])
    in_view_margin: float = Field(0.7, gt=0.0, le=1.0, description="tag centre within this of the image")


class Vary(_Model):
    """What to vary: ``grid`` = the product of every list; ``random`` = ``samples`` draws, each
    parameter uniform in [min, max] (or one of a list)."""

    mode: str = Field("grid", pattern="^(grid|random)$")
    samples: int = Field(1, ge=1, le=100_000)
    seed: int = 0
    params: dict[str, list[Any] | dict[str, float]] = Field(default_factory=dict)


class Holdout(_Model):
    """``ibvs tune``'s held-back set: flown after the search, never during it."""

    thesis_cases: list[str] = Field(
        default_factory=lambda: ["large"], description="names in THESIS_SCENARIOS"
    )
    count: int = Field(10, ge=0, description="random scenarios from the spec's ranges")
    first_seed: int = Field(50_000, ge=0, description="their seeds (away from the tuning set's)")
    compare: list[str] = Field(default_factory=lambda: ["default", "thesis"], description="profiles")


class TuneSpec(_Model):
    """``ibvs tune``: what to search. Each parameter's range is ``{min, max}`` (clipped to the
    running controller's descriptor), ``{}`` for the descriptor's own range, or a list of choices."""

    trials: int = Field(20, ge=1, le=100_000)
    seed: int = 0
    base_profile: str = "default"
    params: dict[str, dict[str, float] | list[Any]] = Field(default_factory=dict)
    objective: str = Field("median", pattern="^(median|mean|max)$",
                           description="settling time statistic over the set to minimise (mean: every "
                           "flight counts; the median of a few ignores the slowest)")
    enqueue: list[dict[str, Any]] = Field(default_factory=list,
                                          description="trials to fly first after the base profile's "
                                          "(known candidates, e.g. another profile's gains)")
    holdout: Holdout = Field(default_factory=Holdout)


class SweepSpec(_Model):
    name: str = "sweep"
    world: Path | None = None
    profiles: list[str] = Field(default_factory=lambda: ["default"])
    params: dict[str, Any] = Field(default_factory=dict, description="set for every flight")
    vary: Vary = Field(default_factory=Vary)
    scenarios: list[ExplicitScenario] = Field(default_factory=list)
    random: RandomScenarios = Field(default_factory=RandomScenarios)
    sim_args: list[str] = Field(default_factory=list, description="extra `ibvs sim` arguments")
    timeout_s: float = Field(60.0, gt=0.0, description="goal timeout, sim s")
    hold_s: float = Field(2.0, ge=0.0, description="sim s after the result where the rest error is taken")
    final_error_limit_mm: float = Field(2.0, gt=0.0, description="a flight is good at rest within this")
    tune: TuneSpec | None = None

    @field_validator("profiles")
    @classmethod
    def _profiles(cls, v: list[str]) -> list[str]:
        if not v:
            raise ValueError("profiles: at least one")
        return v

    @model_validator(mode="after")
    def _seeds(self) -> SweepSpec:
        if self.random.count and self.random.first_seed < len(self.scenarios):
            raise ValueError(
                f"random.first_seed ({self.random.first_seed}) must be >= the number of "
                f"explicit scenarios ({len(self.scenarios)}): seeds below name those"
            )
        return self

    def resolve(self, base: Path) -> SweepSpec:
        """Relative paths (world, profile files) against the spec's folder."""
        out = self.model_copy(deep=True)
        if out.world is not None and not out.world.is_absolute():
            out.world = (base / out.world).resolve()
        out.profiles = [
            str((base / p).resolve()) if p.endswith((".yaml", ".yml")) and not Path(p).is_absolute() else p
            for p in out.profiles
        ]
        return out


class SpecError(ValueError):
    """The spec file is unreadable or invalid; the text says where."""


def load_spec(path: str | Path) -> SweepSpec:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise SpecError(f"cannot read sweep spec {p}: {exc}") from None
    if not isinstance(data, dict):
        raise SpecError(f"{p}: expected a mapping")
    try:
        return SweepSpec.model_validate(data).resolve(p.resolve().parent)
    except ValueError as exc:
        raise SpecError(f"{p}: {exc}") from None


# The goal of a Scenario, field for field as a Flight carries it.
GOAL_FIELDS = ("tag_id", "depth", "x", "y", "yaw_deg")


class Flight(_Model):
    """One flight, complete: what a worker needs to fly it and what a JSON line says it was."""

    id: str
    seed: int  # scenario seed
    variant: int
    scenario: str
    start: tuple[float, float, float, float]
    tag_id: int
    depth: float
    x: float
    y: float
    yaw_deg: float
    features: str
    profile: str
    params: dict[str, Any]
    sim_args: list[str]
    world: str | None = None
    timeout_s: float
    hold_s: float

    def to_scenario(self) -> Scenario:
        return Scenario(self.scenario, self.start, **{k: getattr(self, k) for k in GOAL_FIELDS})

    def stack_key(self) -> tuple[str, tuple[str, ...], str | None]:
        """Flights with the same key can share one running stack."""
        return (self.profile, tuple(self.sim_args), self.world)


def world_tags(world: Path | None) -> dict[int, tuple[float, float]]:
    from services.sim.world import load_world

    return {t.id: (t.x, t.y) for t in load_world(world).tags}


def _u(rng: random.Random, r: Range) -> float:
    return rng.uniform(r[0], r[1])


def scenario_for(
    spec: SweepSpec, seed: int, tags: dict[int, tuple[float, float]] | None = None
) -> tuple[Scenario, str, list[str]]:
    """(scenario, feature set, sim arguments of its weather) of scenario seed ``seed``."""
    if 0 <= seed < len(spec.scenarios):
        e = spec.scenarios[seed]
        return e.scenario(), e.features, e.weather.sim_args(e.sim_seed)
    r = spec.random
    tags = tags if tags is not None else world_tags(spec.world)
    missing = [t for t in r.tags if t not in tags]
    if missing:
        raise SpecError(f"random.tags: {missing} not in the world (it has {sorted(tags)})")
    rng = random.Random(seed)
    for _ in range(10_000):  # rejection: the requested tag must be in view at the start
        tag_id = rng.choice(r.tags)
        tx, ty = tags[tag_id]
        z = _u(rng, r.altitude_m)
        yaw = _u(rng, r.yaw_deg)
        dist, a = _u(rng, r.radius) * z, rng.uniform(-math.pi, math.pi)
        start = (tx + dist * math.cos(a), ty + dist * math.sin(a), z, yaw)
        if tag_in_view(start, (tx, ty), r.in_view_margin):
            break
    else:
        raise SpecError("random: no start within the ranges sees the tag (widen radius/altitude)")
    off, b = _u(rng, r.offset_m), rng.uniform(-math.pi, math.pi)
    sc = Scenario(
        f"seed{seed}",
        start,
        tag_id=tag_id,
        depth=_u(rng, r.depth_m),
        x=off * math.cos(b),
        y=off * math.sin(b),
        yaw_deg=_u(rng, r.goal_yaw_deg),
    )
    features = rng.choice(r.features)
    weather = rng.choice(r.weather)
    return sc, features, weather.sim_args(rng.randrange(weather.seeds))


def variants(spec: SweepSpec) -> list[tuple[str, dict[str, Any]]]:
    """(profile, parameters) of every variant, in variant order."""
    v = spec.vary
    combos: list[dict[str, Any]]
    if not v.params:
        combos = [{}]
    elif v.mode == "grid":
        for k, vals in v.params.items():
            if not isinstance(vals, list) or not vals:
                raise SpecError(f"vary.params.{k}: grid mode takes a non-empty list of values")
        keys = list(v.params)
        combos = [dict(zip(keys, c, strict=True)) for c in itertools.product(*(v.params[k] for k in keys))]
    else:
        rng = random.Random(v.seed)
        combos = []
        for _ in range(v.samples):
            c: dict[str, Any] = {}
            for k, r in v.params.items():
                if isinstance(r, list):
                    c[k] = rng.choice(r)
                elif set(r) == {"min", "max"}:
                    c[k] = rng.uniform(r["min"], r["max"])
                else:
                    raise SpecError(f"vary.params.{k}: random mode takes a list or {{min, max}}")
            combos.append(c)
    return [(prof, {**spec.params, **c}) for prof in spec.profiles for c in combos]


def scenario_seeds(spec: SweepSpec) -> list[int]:
    r = spec.random
    return list(range(len(spec.scenarios))) + list(range(r.first_seed, r.first_seed + r.count))


def flight_for(
    spec: SweepSpec,
    seed: int,
    variant: int = 0,
    tags: dict[int, tuple[float, float]] | None = None,
    _variants: list[tuple[str, dict[str, Any]]] | None = None,
) -> Flight:
    """The flight of (scenario seed, variant): what ``ibvs demo --spec --scenario-seed`` re-flies."""
    vs = _variants if _variants is not None else variants(spec)
    if not 0 <= variant < len(vs):
        raise SpecError(f"variant {variant}: the spec has variants 0..{len(vs) - 1}")
    sc, features, weather_args = scenario_for(spec, seed, tags)
    profile, params = vs[variant]
    return Flight(
        id=f"s{seed}-v{variant}",
        seed=seed,
        variant=variant,
        scenario=sc.name,
        start=sc.start,
        **{k: getattr(sc, k) for k in GOAL_FIELDS},
        features=features,
        profile=profile,
        params=params,
        sim_args=[*spec.sim_args, *weather_args],
        world=str(spec.world) if spec.world else None,
        timeout_s=spec.timeout_s,
        hold_s=spec.hold_s,
    )


def expand(spec: SweepSpec) -> list[Flight]:
    """Every flight of the sweep: each scenario seed x each variant."""
    tags = world_tags(spec.world) if spec.random.count else None
    vs = variants(spec)
    return [flight_for(spec, s, v, tags, vs) for s in scenario_seeds(spec) for v in range(len(vs))]


def sweep_default() -> SweepSpec:
    """The spec of a seed given without one (``ibvs demo --scenario-seed N``): the default ranges."""
    return SweepSpec()
