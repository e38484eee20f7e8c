"""The ``scenes`` section of a manifest: physics-dropped BOP scenes (schema and checks).

Same style as :mod:`nerfpose.spec.manifest`: frozen dataclasses, bounds in field metadata and a
``check(path)`` per section raising :class:`SchemaError` naming the field. A ``[lo, hi]``
pair is a range a value is drawn from uniformly (per scene, light or view); ``lo == hi``
fixes it. Units are in the field names (``_m`` metres, ``_deg`` degrees, ``_s`` seconds,
``_mm`` millimetres, ``_w`` watts).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Literal

from .schema import SchemaError


def _check_range(path: str, pair: tuple[float, float]) -> None:
    if pair[1] < pair[0]:
        raise SchemaError(path, f"expected [lo, hi] with lo <= hi, got {list(pair)}")


@dataclass(frozen=True)
class CameraShellSpec:
    """Views on a shell around the scene's point of interest (the mean of the objects' box centres).

    ``elevation_deg`` is measured from the world horizontal (Z up); ``inplane_deg`` is the
    largest random roll about the optical axis (0 keeps image "up" towards +Z). A view is
    rejected and redrawn when the camera is closer than ``min_distance_m`` to any object or
    to the floor, or when no object is visible from it.
    """

    radius_m: tuple[float, float] = field(default=(0.35, 0.6), metadata={"gt": 0})
    elevation_deg: tuple[float, float] = field(default=(25.0, 70.0), metadata={"ge": -89.0, "le": 89.0})
    inplane_deg: float = field(default=0.0, metadata={"ge": 0, "le": 180})
    min_distance_m: float = field(default=0.1, metadata={"ge": 0})
    max_tries: int = field(default=200, metadata={"ge": 1})  # per view, before the scene is redrawn

    def check(self, path: str) -> None:
        _check_range(f"{path}.radius_m", self.radius_m)
        _check_range(f"{path}.elevation_deg", self.elevation_deg)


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
    fps: int = field(default=24, metadata={"ge": 1})
    # 40 Bullet steps per frame (960 Hz at 24 fps): at Blender's 10, thin rods and test tubes
    # lying on the floor gain energy from the solver and roll off (measured, 3 in 47 objects).
    substeps: int = field(default=40, metadata={"ge": 1})
    solver_iterations: int = field(default=20, metadata={"ge": 1})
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


@dataclass(frozen=True)
class ScenesSpec:
    """Physics-dropped scenes written as BOP ``train_pbr/<scene:06d>/`` folders.

    ``scenes_per_job`` scenes share one Blender process (the process restarts after them).
    ``objects_per_scene`` is the [min, max] number of distinct manifest objects per scene,
    both capped at the number of objects (so a one-object manifest makes one-object scenes).
    ``samples`` overrides ``render.samples`` for the scene renders (other render settings
    are shared with the captures).
    """

    count: int = field(default=4, metadata={"ge": 1})
    scenes_per_job: int = field(default=4, metadata={"ge": 1})
    objects_per_scene: tuple[int, int] = field(default=(2, 4), metadata={"ge": 1})
    views_per_scene: int = field(default=4, metadata={"ge": 1})
    resolution: tuple[int, int] = (128, 128)  # width, height in pixels
    fov_deg: float = field(default=50.0, metadata={"gt": 0, "lt": 180})
    samples: int | None = field(default=None, metadata={"ge": 1})
    # Colour images: jpg (quality 95, as BOP's PBR sets) or png; unset = by split name,
    # jpg in *_pbr splits and png in test/val splits (formats.bop.rgb_format_for_split).
    rgb_format: Literal["jpg", "png"] | None = None
    camera: CameraShellSpec = field(default_factory=CameraShellSpec)
    lights: SceneLightsSpec = field(default_factory=SceneLightsSpec)
    floor: FloorSpec = field(default_factory=FloorSpec)
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)

    def check(self, path: str) -> None:
        _check_range(f"{path}.objects_per_scene", self.objects_per_scene)
        for i, v in enumerate(self.resolution):
            if not 1 <= v <= 8192:
                raise SchemaError(f"{path}.resolution[{i}]", f"expected 1..8192 pixels, got {v}")
        if self.physics.min_objects > self.objects_per_scene[0]:  # the smallest scene could never be kept
            raise SchemaError(f"{path}.physics.min_objects",
                              f"expected at most objects_per_scene min ({self.objects_per_scene[0]}), got {self.physics.min_objects}")


def validate_scenes(scenes: ScenesSpec | None, n_objects: int, check_texture_folder: Callable[[str, str], None]) -> None:
    """Checks of the scenes section that need the rest of the manifest or the file system.

    The manifest hands in what they need (its object count, its texture-folder check taking
    ``(value, field path)``), so this section never imports the manifest it belongs to.
    """
    if scenes is None:
        return
    if scenes.physics.min_objects > n_objects:
        raise SchemaError("scenes.physics.min_objects", f"expected at most {n_objects} (the number of objects), "
                          f"got {scenes.physics.min_objects}")
    check_texture_folder(scenes.floor.textures, "scenes.floor.textures")
