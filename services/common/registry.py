"""A named registry of plug-ins (feature sets, control laws, detector backends) without import
circles: the registry lists its built-ins as ``"module:attribute"`` references and loads each
on first use; third-party packages add theirs through an entry-point group (pytest's model):

    # a plug-in's pyproject.toml
    [project.entry-points."aerial_ibvs.laws"]
    mylaw = "my_pkg.my_law:MyLaw"

A plug-in module imports the seam's base classes, never the registry, so nothing imports its
built-ins back. ``register`` adds an object at run time (tests). A reference that fails to load
is logged and named in the unknown-name error, never a crash of the service asking.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Mapping
from importlib.metadata import entry_points
from typing import Any

log = logging.getLogger(__name__)

GROUP_PREFIX = "aerial_ibvs."


class Registry:
    """``name -> object`` for one seam. ``builtins`` maps names to ``"module:attribute"``; the
    entry-point group ``aerial_ibvs.<group>`` adds (never replaces) names; :meth:`register` wins."""

    def __init__(self, group: str, builtins: Mapping[str, str], kind: str) -> None:
        self.group = GROUP_PREFIX + group
        self.kind = kind  # "feature set", "control law", ... for the messages
        self._refs: dict[str, str] = dict(builtins)
        self._loaded: dict[str, Any] = {}
        self._failed: dict[str, str] = {}  # name -> why it did not load
        self._scanned = False
        self.version = 0  # bumped whenever the set of objects changes (callers cache on it)

    def _scan(self) -> None:
        # entry points are read once per process: a plug-in installed later needs a restart
        if self._scanned:
            return
        self._scanned = True
        for ep in entry_points(group=self.group):
            if ep.name in self._refs:
                log.warning("%s plug-in %r (%s) ignored: the name is built in", self.kind, ep.name, ep.value)
                continue
            self._refs[ep.name] = ep.value

    def names(self) -> list[str]:
        """Every known name (built-in, plug-in, registered), sorted; loads nothing."""
        self._scan()
        return sorted({*self._refs, *self._loaded})

    def get(self, name: str) -> Any:
        """The object ``name``; KeyError with the known names (and why a plug-in failed)."""
        if name in self._loaded:
            return self._loaded[name]
        self._scan()
        ref = self._refs.get(name)
        if ref is not None and name not in self._failed:
            try:
                module, _, attr = ref.partition(":")
                obj: Any = importlib.import_module(module)
                for part in attr.split(".") if attr else ():
                    obj = getattr(obj, part)
            except Exception as exc:  # a broken plug-in is reported, not fatal
                self._failed[name] = f"{type(exc).__name__}: {exc}"
                log.error("%s %r (%s) failed to load: %s", self.kind, name, ref, self._failed[name])
            else:
                self._loaded[name] = obj
                self.version += 1
                return obj
        raise KeyError(self.unknown(name))

    def unknown(self, name: str) -> str:
        """The message for a name that is not (or could not be) loaded."""
        known = [n for n in self.names() if n not in self._failed]
        msg = f"unknown {self.kind} {name!r} (known: {', '.join(known)})"
        if name in self._failed:
            msg = f"{self.kind} {name!r} failed to load: {self._failed[name]} (known: {', '.join(known)})"
        return msg

    def load_all(self) -> dict[str, Any]:
        """Every object that loads, by name (broken plug-ins logged and left out)."""
        out = {}
        for n in self.names():
            try:
                out[n] = self.get(n)
            except KeyError:
                pass
        return out

    def register(self, name: str, obj: Any) -> Any:
        self._loaded[name] = obj
        self._failed.pop(name, None)
        self.version += 1
        return obj

    def unregister(self, name: str) -> None:
        """Forget a :meth:`register` ed object (tests); a built-in reloads on next use."""
        self._loaded.pop(name, None)
        self.version += 1
