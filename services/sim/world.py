"""World file: AprilTags on the ground, ground colour, light. YAML, validated with pydantic.

A tag with ``yaw_deg: 0`` lies with the top of its printed pattern toward world +x, so that a
robot with yaw 0 (image-up = body forward = world +x) sees it upright. ``size`` is the edge of
the black square (the AprilTag "tag size"); the printed face with its one-cell white margin is
``size * 10 / 8`` (0.25 m for a 0.20 m tag).
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from schemas import TagInfo, Vector3, WorldInfo
from schemas.messages import TagFamily

DEFAULT_WORLD_NAME = "default_world.yaml"
# Standard print layout of 36h11: 8x8 black-bordered code inside a 1-cell white margin.
TAG_CELLS_BLACK = 8
TAG_CELLS_TOTAL = 10


class WorldError(ValueError):
    """An invalid world file; the message names the file and the offending field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TagSpec(_Strict):
    id: int = Field(ge=0, le=586, description="36h11 id (0..586)")
    family: TagFamily = "36h11"
    size: float = Field(default=0.20, gt=0.0, le=5.0, allow_inf_nan=False,
                        description="black-square edge, m")
    x: float = Field(allow_inf_nan=False, description="tag centre, world, m")
    y: float = Field(allow_inf_nan=False, description="tag centre, world, m")
    yaw_deg: float = Field(default=0.0, allow_inf_nan=False,
                           description="about world z; 0 = top of the print toward world +x")

    @model_validator(mode="after")
    def _family(self) -> TagSpec:
        if self.family != "36h11":
            raise ValueError("family: only 36h11 textures can be generated")
        return self

    @property
    def yaw(self) -> float:
        return math.radians(self.yaw_deg)

    @property
    def face_size(self) -> float:
        """Edge of the printed face including the white margin, m."""
        return self.size * TAG_CELLS_TOTAL / TAG_CELLS_BLACK

    def corners_world(self) -> list[tuple[float, float, float]]:
        """World corners of the black square in the order of the tag's official image:
        top-left, top-right, bottom-right, bottom-left (z = top surface of the tag)."""
        h = self.size / 2
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        # Tag-local (forward = top of the print, left = left of the print) at yaw 0:
        # top = +x, left = +y.
        local = [(h, h), (h, -h), (-h, -h), (-h, h)]
        return [(self.x + c * a - s * b, self.y + s * a + c * b, TAG_TOP_Z) for a, b in local]

    def info(self) -> TagInfo:
        return TagInfo(id=self.id, family=self.family, size=self.size,
                       position=Vector3(x=self.x, y=self.y, z=TAG_TOP_Z), yaw=self.yaw)


TAG_THICKNESS = 0.002  # m; tags are thin boxes lying on the ground
TAG_TOP_Z = TAG_THICKNESS


class GroundSpec(_Strict):
    rgb: tuple[float, float, float] = Field(default=(0.45, 0.45, 0.45))

    @model_validator(mode="after")
    def _range(self) -> GroundSpec:
        if not all(0.0 <= c <= 1.0 for c in self.rgb):
            raise ValueError("rgb: components must be in 0..1")
        return self


class LightSpec(_Strict):
    ambient: float = Field(default=0.4, ge=0.0, le=1.0)
    diffuse: float = Field(default=0.6, ge=0.0, le=1.0)


class World(_Strict):
    tags: list[TagSpec] = Field(default_factory=list)
    ground: GroundSpec = Field(default_factory=GroundSpec)
    light: LightSpec = Field(default_factory=LightSpec)

    @model_validator(mode="after")
    def _unique(self) -> World:
        ids = [t.id for t in self.tags]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"tags: duplicate ids {dup}")
        return self

    def info(self) -> WorldInfo:
        return WorldInfo(tags=[t.info() for t in self.tags])

    def tag(self, tag_id: int) -> TagSpec:
        for t in self.tags:
            if t.id == tag_id:
                return t
        raise KeyError(f"no tag {tag_id} in the world")


def _format_error(source: str, exc: ValidationError) -> str:
    parts = []
    for e in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in e["loc"]) or "<root>"
        parts.append(f"{loc}: {e['msg']}")
    return f"invalid world file {source}: " + "; ".join(parts)


def parse_world(data: object, source: str = "<data>") -> World:
    """Validate a parsed YAML document; :class:`WorldError` names the offending field."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise WorldError(f"invalid world file {source}: expected a mapping at the top level")
    try:
        return World.model_validate(data)
    except ValidationError as exc:
        raise WorldError(_format_error(source, exc)) from None


def load_world(path: str | Path | None = None) -> World:
    """Load a world file; ``None`` loads the default world shipped with the package."""
    if path is None:
        text = resources.files("services.sim").joinpath(DEFAULT_WORLD_NAME).read_text()
        source = DEFAULT_WORLD_NAME
    else:
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise WorldError(f"cannot read world file {p}: {exc}") from None
        source = str(p)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise WorldError(f"invalid world file {source}: not YAML ({exc})") from None
    return parse_world(data, source)
