"""Manifest schema (version 1) and its validation.

A manifest is the whole specification of a dataset build. ``load_manifest`` parses the YAML
into typed frozen dataclasses and checks everything that needs no mesh loaded (types and
bounds, library folders, shader presets, that mesh files exist, texture folders hold
images), so a bad manifest fails in a second with one line naming the field, before
anything is written. Loading and checking the meshes themselves (they parse, are solids,
have a plausible size, leave the cameras outside) is the next step,
:func:`nerfpose.spec.resolve.resolve_objects`, still before any job is planned or rendered.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
import os
import re
from pathlib import Path
from typing import Literal, Union

import yaml

from . import blender_limits as bl
from .schema import SchemaError, load_dataclass
from .scenes import ScenesSpec, validate_scenes
from .yaml_strict import DuplicateKeyError, load_yaml

MANIFEST_VERSION = 1
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff")


class ManifestError(SchemaError):
    """A manifest error; str() is one line: ``<file>: <field path>: <what was expected>``."""

    def __init__(self, path: str, message: str, file: Path | str):
        ValueError.__init__(self, ": ".join(str(p) for p in (file, path, message) if p))
        self.path, self.reason, self.file = path, message, Path(file)


@dataclass(frozen=True)
class MeshSpec:
    """Either a procedural asset (``procedural`` + ``params``) or a mesh ``file`` with its ``unit``."""

    procedural: str | None = None
    params: dict = field(default_factory=dict)
    file: str | None = None
    unit: Literal["m", "cm", "mm", "in"] = "m"
    # A BOP models_info.json giving the file's symmetries (the entry of the id in its obj_<id> name).
    models_info: str | None = None

    def check(self, path: str) -> None:
        if (self.procedural is None) == (self.file is None):
            raise SchemaError(path, "expected exactly one of 'procedural' or 'file'")
        if self.file is not None and self.params:
            raise SchemaError(f"{path}.params", "only procedural meshes take params")


@dataclass(frozen=True)
class LibrarySpec:
    """A folder of BOP models (``obj_<id:06d>.ply``, e.g. a BOP dataset's ``models/``).

    Each model becomes one object with id ``id_offset + <BOP id>``; symmetries come from the
    folder's ``models_info.json`` when it has one. ``folder`` may use ``${VARIABLES}``.
    """

    folder: str
    unit: Literal["m", "cm", "mm", "in"] = "mm"
    ids: tuple[int, ...] | None = None  # BOP ids to take; default: every model in the folder
    id_offset: int = field(default=0, metadata={"ge": 0})
    name: str | None = None  # prefix of object names, default the folder's parent's name


@dataclass(frozen=True)
class ObjectSpec:
    """One object (``id`` + ``mesh``), or a whole mesh ``library``; both need a ``shader``."""

    shader: str  # "family/preset", e.g. "glass/clear"
    id: int | None = field(default=None, metadata={"ge": 1})
    mesh: MeshSpec | None = None
    library: LibrarySpec | None = None
    name: str | None = None
    # false: no NeRF capture of this object (e.g. opaque pretraining objects: the mesh renderer
    # draws them); it still appears in scenes and models/
    capture: bool = True

    def check(self, path: str) -> None:
        if (self.mesh is None) == (self.library is None):
            raise SchemaError(path, "expected exactly one of 'mesh' (with 'id') or 'library'")
        if self.mesh is not None and self.id is None:
            raise SchemaError(f"{path}.id", "missing required key (expected an integer)")
        if self.library is not None and self.id is not None:
            raise SchemaError(f"{path}.id", "a library takes 'library.id_offset', not 'id'")


# Far above any capture or scene set one build makes, and far below what would take the planner
# minutes or the memory of the machine (it plans about 1 ms and 7 kB per scene).
MAX_CAPTURE_VIEWS = 1_000_000


@dataclass(frozen=True)
class LinearRange:
    """``count`` values evenly spaced from ``min`` to ``max`` inclusive."""

    min: float
    max: float
    count: int = field(metadata={"ge": 1, "le": 10_000})

    def check(self, path: str) -> None:
        if self.max < self.min:
            raise SchemaError(f"{path}.max", f"expected max >= min ({self.min}), got {self.max}")

    def values(self) -> list[float]:
        if self.count == 1:
            return [self.min]
        step = (self.max - self.min) / (self.count - 1)
        return [self.min + i * step for i in range(self.count)]


@dataclass(frozen=True)
class SpheresSpec:
    radii: tuple[float, ...] = field(default=(1.5, 2.0, 2.6), metadata={"gt": 0, "min_len": 1})
    unit: Literal["diameter", "m"] = "diameter"
    elevations_deg: Union[tuple[float, ...], LinearRange] = (-20.0, 10.0, 40.0, 70.0)
    azimuths: int = field(default=8, metadata={"ge": 1, "le": 10_000})
    stagger: bool = True

    def check(self, path: str) -> None:
        if self.views_per_sphere() * len(self.radii) > MAX_CAPTURE_VIEWS:  # before any list is built
            raise SchemaError(path, f"expected at most {MAX_CAPTURE_VIEWS:,} views per object (radii x elevations x "
                              f"azimuths), got {self.views_per_sphere() * len(self.radii):,}")
        if list(self.radii) != sorted(set(self.radii)):
            raise SchemaError(f"{path}.radii", f"expected distinct radii in increasing order, got {list(self.radii)}")
        if self.unit == "diameter" and self.radii[0] <= 0.5:
            raise SchemaError(f"{path}.radii[0]", f"expected > 0.5 diameters (cameras outside the object), got {self.radii[0]}")
        for i, el in enumerate(self.elevation_list()):
            if not -90.0 <= el <= 90.0:
                raise SchemaError(f"{path}.elevations_deg", f"expected elevations within [-90, 90], got {el}")

    def elevation_list(self) -> list[float]:
        e = self.elevations_deg
        return e.values() if isinstance(e, LinearRange) else list(e)

    def views_per_sphere(self) -> int:
        e = self.elevations_deg
        return (e.count if isinstance(e, LinearRange) else len(e)) * self.azimuths


@dataclass(frozen=True)
class SplitsSpec:
    val: float = field(default=0.1, metadata={"ge": 0, "lt": 1})
    test: float = field(default=0.1, metadata={"ge": 0, "lt": 1})


@dataclass(frozen=True)
class RoomSpec:
    """The textured cube around the object; ``half_size`` is a multiple of the largest sphere radius."""

    half_size: float = field(default=1.6, metadata={"gt": 1.05})
    textures: str = "procedural"  # or a folder of images, relative to the manifest


@dataclass(frozen=True)
class LightsSpec:
    """Four point lights, one near each side wall; ``intensity`` 1 is a neutral exposure."""

    intensity: float = field(default=1.0, metadata={"gt": 0})
    height: float = field(default=0.35, metadata={"ge": -0.9, "le": 0.9})  # fraction of the room half-size
    radius: float = field(default=0.05, metadata={"ge": 0})  # soft-shadow radius, fraction of half-size


@dataclass(frozen=True)
class CaptureSpec:
    resolution: tuple[int, int] = (128, 128)  # width, height in pixels
    fov_deg: float = field(default=40.0, metadata={"gt": 0, "le": bl.MAX_FOV_DEG})
    spheres: SpheresSpec = field(default_factory=SpheresSpec)
    splits: SplitsSpec = field(default_factory=SplitsSpec)
    room: RoomSpec = field(default_factory=RoomSpec)
    lights: LightsSpec = field(default_factory=LightsSpec)

    def check(self, path: str) -> None:
        for i, v in enumerate(self.resolution):
            if not bl.MIN_RESOLUTION_PX <= v <= 16384:
                raise SchemaError(f"{path}.resolution[{i}]", f"expected {bl.MIN_RESOLUTION_PX}..16384 pixels, got {v}")
        if (why := bl.check_fov_per_pixel(self.fov_deg, self.resolution[0])) is not None:
            raise SchemaError(f"{path}.fov_deg", why)
        n = self.spheres.views_per_sphere() * len(self.spheres.radii)
        if round(self.splits.val * n) + round(self.splits.test * n) >= n:
            raise SchemaError(f"{path}.splits", f"val + test leave no training view out of {n}")


@dataclass(frozen=True)
class LightPathsSpec:
    """Cycles bounce limits; glass needs deep transmission, metal deep glossy (DESIGN §6).

    A value left out comes from the render preset.
    """

    max: int | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_BOUNCES})
    diffuse: int | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_BOUNCES})
    glossy: int | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_BOUNCES})
    transmission: int | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_BOUNCES})
    transparent: int | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_BOUNCES})
    volume: int | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_BOUNCES})
    caustics: bool | None = None


@dataclass(frozen=True)
class RenderSpec:
    """Cycles settings: a measured ``preset`` (nerfpose/spec/render_presets.py) plus explicit overrides.

    After loading, every field holds a concrete value (the preset resolved), so job specs and
    the index record exactly what rendered.
    """

    preset: Literal["draft", "default", "final"] = "default"
    device: Literal["auto", "cpu", "cuda", "optix", "hip"] = "cpu"
    threads: int = field(default=0, metadata={"ge": 0, "le": bl.MAX_RENDER_THREADS})  # 0 = Blender's automatic choice
    samples: int | None = field(default=None, metadata={"ge": 1, "le": bl.MAX_SAMPLES})
    # 0 disables adaptive sampling
    adaptive_threshold: float | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_ADAPTIVE_THRESHOLD})
    adaptive_min_samples: int | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_ADAPTIVE_MIN_SAMPLES})
    denoise: bool | None = None
    denoiser: Literal["openimagedenoise", "optix"] | None = None
    denoise_passes: Literal["rgb", "rgb_albedo", "rgb_albedo_normal"] | None = None
    denoise_prefilter: Literal["none", "fast", "accurate"] | None = None
    filter_width: float | None = field(default=None, metadata={"ge": bl.MIN_FILTER_WIDTH_PX, "le": bl.MAX_FILTER_WIDTH_PX})
    clamp_direct: float | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_CLAMP})  # 0 = no clamping
    clamp_indirect: float | None = field(default=None, metadata={"ge": 0, "le": bl.MAX_CLAMP})
    tile_size: int | None = field(default=None, metadata={"ge": bl.MIN_TILE_SIZE_PX, "le": bl.MAX_TILE_SIZE_PX})
    persistent_data: bool | None = None
    path_guiding: bool | None = None  # Cycles path guiding (CPU only)
    light_tree: bool | None = None
    light_paths: LightPathsSpec | None = None

    def resolved(self) -> "RenderSpec":
        """This spec with every setting the manifest left out taken from the preset."""
        from .render_presets import resolve

        lp = self.light_paths
        overrides = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("preset", "device", "threads")}
        overrides["light_paths"] = asdict(lp) if lp is not None else {}
        values = resolve(self.preset, overrides)
        values["light_paths"] = LightPathsSpec(**values["light_paths"])
        return replace(self, **values)


@dataclass(frozen=True)
class ExecutionSpec:
    """How jobs run; never part of a job's spec hash (changing it reruns nothing)."""

    workers: int = field(default=1, metadata={"ge": 1})  # local jobs at once
    scheduler: str | None = None  # Dask distributed address, e.g. tcp://127.0.0.1:8786
    timeout_s: float = field(default=3600.0, metadata={"gt": 0})  # per job attempt
    retries: int = field(default=1, metadata={"ge": 0})  # extra attempts after a failure

    def check(self, path: str) -> None:
        if self.scheduler is not None and "://" not in self.scheduler:
            raise SchemaError(f"{path}.scheduler", f"expected an address like tcp://host:port, got {self.scheduler!r}")


@dataclass(frozen=True)
class Manifest:
    version: int
    name: str
    seed: int = field(metadata={"ge": 0})
    objects: list[ObjectSpec] = field(metadata={"min_len": 1})
    output: str | None = None
    shaders: str | None = None  # folder of preset files; default: the repository's shaders/
    capture: CaptureSpec = field(default_factory=CaptureSpec)
    render: RenderSpec = field(default_factory=RenderSpec)
    execution: ExecutionSpec = field(default_factory=ExecutionSpec)
    # physics-dropped BOP scenes (spec/scenes.py): one section, or a list of them, one per split
    scenes: ScenesSpec | list[ScenesSpec] | None = field(default=None, metadata={"min_len": 1})
    # settings of `nerfpose experiment` (checked by nerfpose/experiment/config.py); builds ignore them
    experiment: dict | None = None
    # Where the manifest file lives: relative paths resolve against it. Not a YAML key.
    base_dir: Path = field(default=Path("."), compare=False, repr=False, init=False)
    # Field path of each object after library expansion, for error messages. Not a YAML key.
    object_origins: tuple = field(default=(), compare=False, repr=False, init=False)

    def check(self, path: str) -> None:
        if self.version != MANIFEST_VERSION:
            raise SchemaError("version", f"expected {MANIFEST_VERSION}, got {self.version}")
        if not DATASET_NAME.match(self.name):  # it names the default output folder, build/<name>
            raise SchemaError("name", f"expected letters, digits, '.', '-' or '_' (a folder name, no path), got {self.name!r}")
        _check_unique_ids([(f"objects[{i}].id", o.id) for i, o in enumerate(self.objects) if o.id is not None])

    def resolve(self, relpath: str) -> Path:
        """A manifest path: ``${VARIABLES}`` expanded, relative to the manifest's folder."""
        p = Path(os.path.expandvars(relpath)).expanduser()
        return p if p.is_absolute() else (self.base_dir / p)


def _check_unique_ids(entries: list[tuple[str, int]]) -> None:
    seen: dict[int, str] = {}
    for where, oid in entries:
        if oid in seen:
            raise SchemaError(where, f"duplicate object id {oid} (also {seen[oid]})")
        seen[oid] = where


DATASET_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_UNSET_VAR = re.compile(r"\$\{?([A-Za-z_][A-Za-z0-9_]*)\}?")


def _check_path_vars(value: str, where: str) -> None:
    """Fail naming the field when a ``${VAR}`` in a path is not set in the environment."""
    for name in _UNSET_VAR.findall(value):
        if name not in os.environ:
            raise SchemaError(where, f"environment variable {name} is not set (used in {value!r})")


def expand_libraries(manifest: "Manifest") -> None:
    """Replace each ``library`` entry by one object per model in its folder (in place)."""
    expanded: list[tuple[str, ObjectSpec]] = []
    for i, obj in enumerate(manifest.objects):
        if obj.library is None:
            expanded.append((f"objects[{i}]", obj))
            continue
        lib, where = obj.library, f"objects[{i}].library"
        _check_path_vars(lib.folder, f"{where}.folder")
        folder = manifest.resolve(lib.folder)
        if not folder.is_dir():
            raise SchemaError(f"{where}.folder", f"expected a folder of obj_<id>.ply models, got {str(folder)!r}")
        found = {int(p.stem[4:]): p for p in sorted(folder.glob("obj_*.ply")) if p.stem[4:].isdigit()}
        ids = list(lib.ids) if lib.ids is not None else sorted(found)
        if not ids:
            raise SchemaError(f"{where}.folder", f"no obj_<id>.ply models in {folder}")
        prefix = lib.name or folder.resolve().parent.name
        for bop_id in ids:
            if bop_id not in found:
                raise SchemaError(f"{where}.ids", f"no model obj_{bop_id:06d}.ply in {folder}")
            info = folder / "models_info.json"
            mesh = MeshSpec(file=str(found[bop_id]), unit=lib.unit, models_info=str(info) if info.is_file() else None)
            expanded.append((f"{where} (obj_{bop_id:06d})",
                             ObjectSpec(shader=obj.shader, id=lib.id_offset + bop_id, mesh=mesh, name=f"{prefix}_{bop_id:06d}",
                                        capture=obj.capture)))
    _check_unique_ids([(f"{where}.id", o.id) for where, o in expanded])
    object.__setattr__(manifest, "objects", [o for _, o in expanded])
    object.__setattr__(manifest, "object_origins", tuple(where for where, _ in expanded))


def parse_manifest(data: dict, base_dir: Path) -> Manifest:
    """Typed manifest from already-parsed YAML data (schema checks only, no file access)."""
    manifest = load_dataclass(Manifest, data)
    object.__setattr__(manifest, "base_dir", Path(base_dir))
    object.__setattr__(manifest, "render", manifest.render.resolved())
    return manifest


def load_manifest(path: str | Path) -> Manifest:
    """Read, parse and validate a manifest (no mesh loaded); raises ManifestError naming file and field.

    The meshes are loaded and checked next, by :func:`nerfpose.spec.resolve.resolve_objects`.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ManifestError("", f"cannot read manifest ({exc.strerror})", path) from exc
    except UnicodeDecodeError as exc:
        raise ManifestError("", f"not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start})", path) from None
    try:
        data = load_yaml(text)
    except DuplicateKeyError as exc:
        raise ManifestError("", f"line {exc.problem_mark.line + 1}: {exc.problem}", path) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ManifestError("", f"not valid YAML{where}", path) from exc
    try:
        manifest = parse_manifest(data, path.resolve().parent)
        validate_resources(manifest)
    except SchemaError as exc:
        raise ManifestError(exc.path, exc.reason, path) from exc
    return manifest


def validate_resources(manifest: Manifest) -> None:
    """Checks that touch files but load no mesh: libraries, presets, mesh files exist, texture folders."""
    # Imported here: assets pulls in trimesh, which the schema-only path does not need.
    from ..assets import procedural_names
    from .shaders import ShaderError, load_presets

    expand_libraries(manifest)
    if manifest.shaders:
        _check_path_vars(manifest.shaders, "shaders")
    try:
        presets = load_presets(manifest.resolve(manifest.shaders) if manifest.shaders else None)
    except ShaderError as exc:
        raise SchemaError("shaders", str(exc)) from exc
    for obj, where in zip(manifest.objects, manifest.object_origins):
        if obj.shader not in presets:
            raise SchemaError(f"{where}.shader", f"unknown shader preset {obj.shader!r} (expected one of: {', '.join(sorted(presets))})")
        if obj.mesh.procedural is not None and obj.mesh.procedural not in procedural_names():
            raise SchemaError(f"{where}.mesh.procedural", f"unknown procedural mesh {obj.mesh.procedural!r} (expected one of: {', '.join(procedural_names())})")
        if obj.mesh.file is not None:
            _check_path_vars(obj.mesh.file, f"{where}.mesh.file")
        if obj.mesh.file is not None and not manifest.resolve(obj.mesh.file).is_file():
            raise SchemaError(f"{where}.mesh.file", f"mesh file not found: {manifest.resolve(obj.mesh.file)}")
    check_texture_folder(manifest, manifest.capture.room.textures, "capture.room.textures")
    validate_scenes(manifest.scenes, [o.id for o in manifest.objects], lambda value, where: check_texture_folder(manifest, value, where))


def check_texture_folder(manifest: Manifest, value: str, where: str) -> None:
    """``value`` is 'procedural' or a folder (relative to the manifest) holding images."""
    if value == "procedural":
        return
    _check_path_vars(value, where)
    folder = manifest.resolve(value)
    if not folder.is_dir():
        raise SchemaError(where, f"expected 'procedural' or an existing folder of images, got {value!r}")
    images = texture_images(folder)
    if not images:
        raise SchemaError(where, f"folder {folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")
    from ..formats.images import image_problem  # here: PIL and OpenEXR only when a folder is given

    for img in images:
        problem = image_problem(img)
        if problem:
            raise SchemaError(where, f"{img}: not a readable image ({problem})")


def texture_images(folder: Path) -> list[Path]:
    """Images of a texture folder, sorted so draws from it are reproducible."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
