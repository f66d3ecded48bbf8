"""Detector backends: one module each, registered by name.

A backend turns a gray frame into :class:`schemas.TagDetection` s in our corner order and pixel
convention (:mod:`services.detector.conventions`). It is built from the :class:`Detector`'s
settings by a factory that its module registers with :func:`register`. A new backend is one new
module here plus one line in :data:`BUILTIN` (its name -> its module, imported on first use, so an
optional dependency costs nothing until asked for).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np

from schemas import TagDetection
from services.detector.conventions import Roi

if TYPE_CHECKING:
    from services.detector.detect import Detector

BUILTIN: dict[str, str] = {
    "opencv": "services.detector.backends.opencv",
    "pupil": "services.detector.backends.pupil",
}


class DetectorBackend(Protocol):
    """What :class:`~services.detector.detect.Detector` calls."""

    supports_roi: bool  # True: ``detect(gray, roi)`` searches the window only

    def detect(self, gray: np.ndarray, roi: Roi | None = None) -> list[TagDetection]:
        """Tags in ``gray`` (2-D uint8, C-contiguous), corners on the full image."""
        ...


Factory = Callable[["Detector"], DetectorBackend]
_FACTORIES: dict[str, Factory] = {}


def register(name: str) -> Callable[[Factory], Factory]:
    """Decorator: ``@register("mine") def make(settings: Detector) -> DetectorBackend``."""
    def deco(factory: Factory) -> Factory:
        _FACTORIES[name] = factory
        return factory
    return deco


def names() -> tuple[str, ...]:
    return tuple(dict.fromkeys([*BUILTIN, *_FACTORIES]))


def create(name: str, settings: Detector) -> DetectorBackend:
    """The backend ``name`` built for ``settings``; ValueError with the choices if unknown."""
    if name not in _FACTORIES and name in BUILTIN:
        importlib.import_module(BUILTIN[name])
    if name not in _FACTORIES:
        raise ValueError(f"backend {name!r}: one of {', '.join(names())}")
    return _FACTORIES[name](settings)
