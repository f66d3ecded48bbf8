"""Optional disturbances, all off by default: wind (constant plus gusts), camera Gaussian noise,
hiding a tag for a time span. Random ones draw from generators seeded by the simulator's seed and
re-seeded at every reset, so an episode is reproducible bit for bit."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Wind:
    """Wind velocity (world, m/s) = ``velocity`` + gusts (Ornstein-Uhlenbeck per axis, standard
    deviation ``gust_sigma`` m/s, correlation time ``gust_tau`` s). The force on the body is
    ``drag_coef * (wind - v_body)``, N (linear drag of the airframe relative to the air)."""

    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma: float = 0.0
    gust_tau: float = 2.0
    drag_coef: float = 0.3  # N per m/s

    @property
    def enabled(self) -> bool:
        return any(v != 0.0 for v in self.velocity) or self.gust_sigma > 0.0


@dataclass(frozen=True)
class TagHide:
    """Hide tag ``tag_id`` from the camera between ``t0`` and ``t1`` s of episode sim time."""

    tag_id: int
    t0: float
    t1: float

    def __post_init__(self) -> None:
        if not (0.0 <= self.t0 < self.t1) or not math.isfinite(self.t1):
            raise ValueError(f"hide-tag {self.tag_id}: need 0 <= T0 < T1, got {self.t0}..{self.t1}")

    def active(self, t_episode: float) -> bool:
        return self.t0 <= t_episode < self.t1


@dataclass(frozen=True)
class Disturbances:
    wind: Wind = field(default_factory=Wind)
    camera_noise_sigma: float = 0.0  # on the 0..1 gray scale (the thesis tested 0.1)
    hide: tuple[TagHide, ...] = ()

    def __post_init__(self) -> None:
        if not (0.0 <= self.camera_noise_sigma <= 1.0):
            raise ValueError(f"camera noise sigma {self.camera_noise_sigma}: must be in 0..1")


class Gusts:
    """Per-axis Ornstein-Uhlenbeck wind gusts, stepped with the physics (plain floats)."""

    def __init__(self, wind: Wind, seed: int) -> None:
        self.wind = wind
        self.rng = random.Random(seed)
        self.g = [0.0, 0.0, 0.0]

    def step(self, dt: float) -> tuple[float, float, float]:
        w = self.wind
        if w.gust_sigma > 0.0:
            a = dt / w.gust_tau
            b = w.gust_sigma * math.sqrt(2.0 * a)
            g = self.g
            for i in range(3):
                g[i] += -a * g[i] + b * self.rng.gauss(0.0, 1.0)
        return (w.velocity[0] + self.g[0], w.velocity[1] + self.g[1], w.velocity[2] + self.g[2])


def add_noise(gray: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise of ``sigma`` (0..1 scale) on a uint8 image, clipped."""
    noisy = gray.astype(np.float32) + rng.standard_normal(gray.shape, dtype=np.float32) * (sigma * 255.0)
    return np.clip(noisy + 0.5, 0, 255).astype(np.uint8)
