"""The ``scenes`` section of a manifest: physics-dropped BOP scenes (schema and checks).

Same style as :mod:`nerfpose.spec.manifest`: frozen dataclasses, bounds in field metadata and a
``check(path)`` per section raising :class:`SchemaError` naming the field. A ``[lo, hi]``
pair is a range a value is drawn from uniformly (per scene, light or view); ``lo == hi``
fixes it. Units are in the field names (``_m`` metres, ``_deg`` degrees, ``_s`` seconds,
``_mm`` millimetres, ``_w`` watts).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Callable, Literal

from . import blender_limits as bl
from .schema import SchemaError


def _check_range(path: str, pair: tuple[float, float]) -> None:
    if pair[1] < pair[0]:
        raise SchemaError(path, f"expected [lo, hi] with lo <= hi, got {list(pair)}")


DEFAULT_RADIUS_M = (0.35, 0.6)
SPLIT_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
RESERVED_FOLDERS = ("models", "captures", "logs", "records", "nerf")
# scenes per section: planning 100 000 takes about 2 min and 0.7 GB here; more is split over sections
MAX_SCENES = 100_000


@dataclass(frozen=True)
class CameraShellSpec:
    """Views on a shell around a point of interest, at a distance set one of two ways.

    ``radius_m``: every view aims at the mean of the objects' box centres from a distance
    drawn in metres (default ``[0.35, 0.6]`` when neither is given). ``box_px``: view i aims
    at kept object i mod n, from the distance at which that object's diameter spans a number
    of pixels drawn from ``box_px`` (``focal_px * diameter / px``): the framing follows the
    objects actually in the scene, whatever their size or the resolution.
    ``elevation_deg`` is measured from the world horizontal (Z up); ``inplane_deg`` is the
    largest random roll about the optical axis (0 keeps image "up" towards +Z). A view is
    rejected and redrawn when the camera is closer than ``min_distance_m`` to any object or
    to the floor, inside an object's bounding sphere, or sees no object (``box_px``: not its
    target).
    """

    radius_m: tuple[float, float] | None = field(default=None, metadata={"gt": 0})
    box_px: tuple[float, float] | None = field(default=None, metadata={"gt": 0})
    elevation_deg: tuple[float, float] = field(default=(25.0, 70.0), metadata={"ge": -89.0, "le": 89.0})
    inplane_deg: float = field(default=0.0, metadata={"ge": 0, "le": 180})
    min_distance_m: float = field(default=0.1, metadata={"ge": 0})
    max_tries: int = field(default=200, metadata={"ge": 1})  # per view, before the scene is redrawn

    def check(self, path: str) -> None:
        if self.radius_m is not None and self.box_px is not None:
            raise SchemaError(f"{path}.box_px", "expected either radius_m or box_px, not both")
        if self.radius_m is not None:
            _check_range(f"{path}.radius_m", self.radius_m)
        if self.box_px is not None:
            _check_range(f"{path}.box_px", self.box_px)
        _check_range(f"{path}.elevation_deg", self.elevation_deg)

    def radius_range_m(self) -> tuple[float, float] | None:
        """The shell radius range in metres, or None when the distance follows ``box_px``."""
        return None if self.box_px is not None else (self.radius_m or DEFAULT_RADIUS_M)


@dataclass(frozen=True)
class ExposureSpec:
    """Film exposure of the scene images (the ``Standard`` view transform's exposure, in stops).

    ``metered`` (default): each view is rendered once more, quickly (``samples`` samples at
    ``resolution_percent`` of the pixels), and gets the exposure that brings its mean 8-bit
    value to ``target_mean`` (115: what the NeRF captures of the same objects show), lowered
    so that at most ``max_saturated`` of its pixels have a channel at 254 or more, but never
    below the exposure giving ``min_mean``; clamped to ``stops_range``. ``fixed``: every image
    gets ``fixed_stops``. The stops and the metered figures are recorded per image in
    ``nerfpose_scene.json``.
    """

    mode: Literal["metered", "fixed"] = "metered"
    target_mean: float = field(default=115.0, metadata={"gt": 0, "lt": 255})
    min_mean: float = field(default=80.0, metadata={"ge": 0, "lt": 255})
    max_saturated: float = field(default=0.015, metadata={"ge": 0, "le": 1})
    samples: int = field(default=2, metadata={"ge": 1, "le": bl.MAX_SAMPLES})
    resolution_percent: int = field(default=50, metadata={"ge": 5, "le": 100})
    stops_range: tuple[float, float] = (-10.0, 6.0)
    fixed_stops: float = 0.0

    def check(self, path: str) -> None:
        if self.min_mean > self.target_mean:
            raise SchemaError(f"{path}.min_mean", f"expected at most target_mean ({self.target_mean}), got {self.min_mean}")
        _check_range(f"{path}.stops_range", self.stops_range)


@dataclass(frozen=True)
class SceneLightsSpec:
    """Four point lights around the drop area, one per quadrant (azimuth jittered within it).

    ``distance_m`` is the horizontal distance from the drop centre, ``height_m`` the height
    above the floor, ``energy_w`` the power of each light, ``saturation`` that of its colour
    (hue uniform; 0 = white), ``soft_radius_m`` the soft-shadow radius.
    """

    distance_m: tuple[float, float] = field(default=(0.5, 1.0), metadata={"gt": 0})
    height_m: tuple[float, float] = field(default=(0.4, 1.0), metadata={"gt": 0})
    energy_w: tuple[float, float] = field(default=(15.0, 45.0), metadata={"gt": 0})
    saturation: tuple[float, float] = field(default=(0.0, 0.25), metadata={"ge": 0, "le": 1})
    soft_radius_m: float = field(default=0.05, metadata={"ge": 0})

    def check(self, path: str) -> None:
        for name in ("distance_m", "height_m", "energy_w", "saturation"):
            _check_range(f"{path}.{name}", getattr(self, name))


@dataclass(frozen=True)
class FloorSpec:
    """The square floor the objects drop onto: ``size_m`` wide, textured, tilted about world X.

    ``textures`` is ``procedural`` or a folder of images (relative to the manifest). A tilt
    other than 0 is for tests and ramps: objects that roll off the floor are dropped.
    """

    size_m: float = field(default=1.5, metadata={"gt": 0})
    textures: str = "procedural"
    tilt_deg: float = field(default=0.0, metadata={"ge": 0, "lt": 60})


@dataclass(frozen=True)
class PhysicsSpec:
    """Blender rigid-body drop (Bullet): convex-hull shapes on a passive floor box.

    Objects start at random orientations (``orientation: upright`` keeps each model's +Z up,
    turned at random about it), collision-free (bounding spheres apart by
    ``spawn_gap_m``), their lowest point ``drop_height_m`` above the floor, centres within
    ``spawn_radius_m`` of the floor centre. The simulation runs at ``fps`` frames per second,
    ``substeps`` Bullet steps per frame, until every object moved less than ``settle_mm``
    (any hull vertex, absolute motion) over the last ``settle_window_s``, or ``max_time_s``.
    Objects that leave the floor or never settle are removed (logged) and the drop is re-run
    without them; with fewer than ``min_objects`` left the scene is redrawn, up to
    ``max_redraws`` times. Damping is high on purpose: revolved glassware lying on its side
    would otherwise roll for a long time, and Blender's Bullet has no rolling friction: the
    polygonal hull of a cylinder laid at rest on its side even starts rolling by itself on
    the solver's noise. Bullet sleeping stands in for rolling resistance (``sleep``: a body
    slower than ``sleep_linear_m_s`` and ``sleep_angular_rad_s`` for 2 s freezes); a body
    rolling faster keeps going and is removed if it never rests or leaves the floor.
    """

    drop_height_m: tuple[float, float] = field(default=(0.02, 0.25), metadata={"ge": 0})
    orientation: Literal["random", "upright"] = "random"  # upright: the model's +Z up, random turn about it
    spawn_radius_m: float = field(default=0.12, metadata={"ge": 0})
    spawn_gap_m: float = field(default=0.005, metadata={"ge": 0})
    friction: float = field(default=0.8, metadata={"ge": 0})
    restitution: float = field(default=0.05, metadata={"ge": 0, "le": 1})
    linear_damping: float = field(default=0.4, metadata={"ge": 0, "le": 1})
    angular_damping: float = field(default=0.9, metadata={"ge": 0, "le": 1})
    density_kg_m3: float = field(default=2500.0, metadata={"gt": 0})
    collision_margin_m: float = field(default=0.0005, metadata={"ge": 0, "le": 0.01})
    fps: int = field(default=24, metadata={"ge": 1, "le": bl.MAX_FPS})
    # 40 Bullet steps per frame (960 Hz at 24 fps): at Blender's 10, thin rods and test tubes
    # lying on the floor gain energy from the solver and roll off (measured, 3 in 47 objects).
    substeps: int = field(default=40, metadata={"ge": 1, "le": bl.MAX_SUBSTEPS})
    solver_iterations: int = field(default=20, metadata={"ge": 1, "le": bl.MAX_SOLVER_ITERATIONS})
    sleep: bool = True  # Bullet deactivation of bodies slower than both thresholds for 2 s
    sleep_linear_m_s: float = field(default=0.1, metadata={"ge": 0})
    sleep_angular_rad_s: float = field(default=2.0, metadata={"ge": 0})
    max_time_s: float = field(default=8.0, metadata={"gt": 0})
    settle_window_s: float = field(default=0.5, metadata={"gt": 0})
    settle_mm: float = field(default=0.5, metadata={"gt": 0})  # half the 1 mm the acceptance allows
    min_objects: int = field(default=1, metadata={"ge": 1})
    max_redraws: int = field(default=3, metadata={"ge": 0})

    def check(self, path: str) -> None:
        _check_range(f"{path}.drop_height_m", self.drop_height_m)
        if self.settle_window_s >= self.max_time_s:
            raise SchemaError(f"{path}.settle_window_s", f"expected less than max_time_s ({self.max_time_s}), got {self.settle_window_s}")
        if round(self.settle_window_s * self.fps) < 1:
            raise SchemaError(f"{path}.settle_window_s", f"expected at least one frame at {self.fps} fps, got {self.settle_window_s}")
        if round(self.max_time_s * self.fps) + 1 > bl.MAX_FRAME:  # Blender would cut the simulation short
            raise SchemaError(f"{path}.max_time_s", f"expected at most {bl.MAX_FRAME - 1:,} frames at {self.fps} fps "
                              f"({(bl.MAX_FRAME - 1) / self.fps:,.0f} s), got {self.max_time_s}")


@dataclass(frozen=True)
class ScenesSpec:
    """Physics-dropped scenes written as BOP ``<split>/<scene:06d>/`` folders.

    ``scenes`` in a manifest is one such section (its ``split`` defaults to ``train_pbr``) or
    a list of them, one per split (``train_pbr``, ``test``, ``pretrain``, ...): each split's
    scenes draw from seeds keyed by the split's name, so two splits never share a seed, and
    from the objects listed in ``objects`` (default: all of the manifest's). YAML anchors
    (``- &train {...}`` then ``- {<<: *train, split: test, count: 2}``) keep the list short.
    ``scenes_per_job`` scenes share one Blender process (the process restarts after them).
    ``objects_per_scene`` is the [min, max] number of distinct objects per scene, both capped
    at the number the scene can draw from (so a one-object manifest makes one-object scenes).
    ``size_groups`` keeps objects of very different sizes out of one scene (a camera framing
    a 20 cm glass sees a 16 mm nut as a few pixels): ``auto`` sorts the objects by diameter
    and starts a new group whenever one is more than ``size_ratio`` times the smallest of the
    current group; a list of id lists sets the groups by hand; ``none`` puts all in one. A
    scene draws one object uniformly (of the split's objects), then its others from that
    object's group. ``samples`` overrides ``render.samples`` for the scene renders (other
    render settings are shared with the captures).
    """

    split: str = "train_pbr"
    objects: list[int] | None = field(default=None, metadata={"min_len": 1})
    size_groups: Literal["none", "auto"] | list[list[int]] = "none"
    size_ratio: float = field(default=3.0, metadata={"gt": 1})
    count: int = field(default=4, metadata={"ge": 1, "le": MAX_SCENES})
    scenes_per_job: int = field(default=4, metadata={"ge": 1})
    objects_per_scene: tuple[int, int] = field(default=(2, 4), metadata={"ge": 1})
    views_per_scene: int = field(default=4, metadata={"ge": 1, "le": 10_000})
    resolution: tuple[int, int] = (128, 128)  # width, height in pixels
    fov_deg: float = field(default=50.0, metadata={"gt": 0, "le": bl.MAX_FOV_DEG})
    samples: int | None = field(default=None, metadata={"ge": 1, "le": bl.MAX_SAMPLES})
    # Colour images: jpg (quality 95, as BOP's PBR sets) or png; unset = by split name,
    # jpg in *_pbr splits and png in test/val splits (formats.bop.rgb_format_for_split).
    rgb_format: Literal["jpg", "png"] | None = None
    camera: CameraShellSpec = field(default_factory=CameraShellSpec)
    exposure: ExposureSpec = field(default_factory=ExposureSpec)
    lights: SceneLightsSpec = field(default_factory=SceneLightsSpec)
    floor: FloorSpec = field(default_factory=FloorSpec)
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)

    def check(self, path: str) -> None:
        if not SPLIT_NAME.match(self.split) or self.split in RESERVED_FOLDERS:
            raise SchemaError(f"{path}.split", f"expected a folder name of lower-case letters, digits and _ "
                              f"(not {', '.join(RESERVED_FOLDERS)}), got {self.split!r}")
        if isinstance(self.size_groups, list) and not all(self.size_groups):
            raise SchemaError(f"{path}.size_groups", "expected 'auto', 'none' or a list of non-empty lists of object ids")
        if self.camera.box_px is not None and self.camera.box_px[1] > min(self.resolution):
            raise SchemaError(f"{path}.camera.box_px", f"expected at most the image's smaller side ({min(self.resolution)} px), "
                              f"got {list(self.camera.box_px)}")
        _check_range(f"{path}.objects_per_scene", self.objects_per_scene)
        for i, v in enumerate(self.resolution):
            if not bl.MIN_RESOLUTION_PX <= v <= 8192:
                raise SchemaError(f"{path}.resolution[{i}]", f"expected {bl.MIN_RESOLUTION_PX}..8192 pixels, got {v}")
        if (why := bl.check_fov_per_pixel(self.fov_deg, self.resolution[0])) is not None:
            raise SchemaError(f"{path}.fov_deg", why)
        if self.physics.min_objects > self.objects_per_scene[0]:  # the smallest scene could never be kept
            raise SchemaError(f"{path}.physics.min_objects",
                              f"expected at most objects_per_scene min ({self.objects_per_scene[0]}), got {self.physics.min_objects}")


def scene_sections(scenes: ScenesSpec | list[ScenesSpec] | None) -> list[tuple[str, ScenesSpec]]:
    """The manifest's scene sections with their field paths (``scenes`` or ``scenes[i]``)."""
    if scenes is None:
        return []
    if isinstance(scenes, ScenesSpec):
        return [("scenes", scenes)]
    return [(f"scenes[{i}]", sc) for i, sc in enumerate(scenes)]


def validate_scenes(scenes: ScenesSpec | list[ScenesSpec] | None, object_ids: list[int],
                    check_texture_folder: Callable[[str, str], None]) -> None:
    """Checks of the scenes sections that need the rest of the manifest or the file system.

    The manifest hands in what they need (its object ids, its texture-folder check taking
    ``(value, field path)``), so this section never imports the manifest it belongs to.
    """
    known = set(object_ids)
    splits: dict[str, str] = {}
    sections = scene_sections(scenes)
    for path, sc in sections:
        if sc.split in splits:
            raise SchemaError(f"{path}.split", f"duplicate split {sc.split!r} (also {splits[sc.split]}); one section per split")
        splits[sc.split] = path
        for i, oid in enumerate(sc.objects or []):
            if oid not in known:
                raise SchemaError(f"{path}.objects[{i}]", f"unknown object id {oid} (expected one of: {', '.join(map(str, object_ids))})")
            if (sc.objects or []).index(oid) != i:
                raise SchemaError(f"{path}.objects[{i}]", f"object id {oid} listed twice")
        pool = list(sc.objects) if sc.objects is not None else list(object_ids)
        if isinstance(sc.size_groups, list):
            seen: set[int] = set()
            for g, group in enumerate(sc.size_groups):
                for i, oid in enumerate(group):
                    if oid not in pool:
                        raise SchemaError(f"{path}.size_groups[{g}][{i}]", f"object id {oid} is not one this section draws from "
                                          f"(expected one of: {', '.join(map(str, pool))})")
                    if oid in seen:
                        raise SchemaError(f"{path}.size_groups[{g}][{i}]", f"object id {oid} is in two groups")
                    seen.add(oid)
            if seen != set(pool):
                missing = sorted(set(pool) - seen)
                raise SchemaError(f"{path}.size_groups", f"objects {missing} are in no group (every object of the section must be in one)")
        if sc.physics.min_objects > len(pool):
            raise SchemaError(f"{path}.physics.min_objects", f"expected at most {len(pool)} (the number of objects), "
                              f"got {sc.physics.min_objects}")
        first_path, first = sections[0]
        for name in ("resolution", "fov_deg"):
            if getattr(sc, name) != getattr(first, name):
                raise SchemaError(f"{path}.{name}", f"expected the same as {first_path}.{name} ({getattr(first, name)}): "
                                  "the dataset's camera.json holds one camera")
        check_texture_folder(sc.floor.textures, f"{path}.floor.textures")
