"""Detector backends: one module each, registered by name.

A backend turns a gray frame into :class:`schemas.TagDetection` s in our corner order and pixel
convention (:mod:`services.detector.conventions`). It is built from the :class:`Detector`'s
settings by a factory ``make(settings) -> DetectorBackend``. A new backend is one new module
with its factory, named in :data:`BUILTIN` (built in) or by an ``aerial_ibvs.detector_backends``
entry point (a plug-in package). The registry loads a backend's module when it is first
created; :mod:`services.detector.detect` itself imports both built-ins for their settings'
defaults, so they are loaded with it (pupil-apriltags itself only when a pupil backend is made).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np

from schemas import TagDetection
from services.common.registry import Registry
from services.detector.conventions import Roi

if TYPE_CHECKING:
    from services.detector.detect import Detector

BUILTIN: dict[str, str] = {
    "opencv": "services.detector.backends.opencv:make",
    "pupil": "services.detector.backends.pupil:make",
}


class DetectorBackend(Protocol):
    """What :class:`~services.detector.detect.Detector` calls."""

    supports_roi: bool  # True: ``detect(gray, roi)`` searches the window only

    def detect(self, gray: np.ndarray, roi: Roi | None = None) -> list[TagDetection]:
        """Tags in ``gray`` (2-D uint8, C-contiguous), corners on the full image."""
        ...

    # Optional: ``locate(gray) -> list[TagDetection]``, the whole frame's tags with corners good to
    # a pixel or two, cheaper than ``detect`` (a tracker's next window: Detector.locate).


Factory = Callable[["Detector"], DetectorBackend]
REGISTRY = Registry("detector_backends", BUILTIN, "detector backend")


def register(name: str) -> Callable[[Factory], Factory]:
    """Decorator, at run time (tests; packages use the entry point):
    ``@register("mine") def make(settings: Detector) -> DetectorBackend``."""
    def deco(factory: Factory) -> Factory:
        return REGISTRY.register(name, factory)
    return deco


def names() -> tuple[str, ...]:
    """The built-ins first (opencv, the default), then plug-ins and registered ones."""
    return tuple(dict.fromkeys([*BUILTIN, *REGISTRY.names()]))


def create(name: str, settings: Detector) -> DetectorBackend:
    """The backend ``name`` built for ``settings``; ValueError with the choices if unknown."""
    try:
        factory = REGISTRY.get(name)
    except KeyError as exc:  # a plug-in that failed to load says why; otherwise the choices
        why = str(exc.args[0])
        raise ValueError(why if "failed to load" in why else
                         f"backend {name!r}: one of {', '.join(names())}") from None
    return factory(settings)
