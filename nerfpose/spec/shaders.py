"""Glass, metal and opaque (diffuse) material presets (``shaders/*.yaml``) and the once-per-object draw.

A preset maps Principled BSDF parameters to a fixed value or a ``[lo, hi]`` range (colours:
one range per RGB channel). An object draws its material once from its own seed; the drawn
values are recorded and reused wherever the object appears, so the NeRF capture and every
scene show the same instance.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .yaml_strict import load_yaml

DEFAULT_SHADER_DIR = Path(__file__).resolve().parents[2] / "shaders"

# Our parameter name -> Principled BSDF input (Blender 5.0 names) and its valid range.
PRINCIPLED_INPUTS: dict[str, tuple[str, float, float]] = {
    "metallic": ("Metallic", 0.0, 1.0),
    "roughness": ("Roughness", 0.0, 1.0),
    "ior": ("IOR", 1.0, 3.0),
    "transmission": ("Transmission Weight", 0.0, 1.0),
    "anisotropic": ("Anisotropic", 0.0, 1.0),
    "anisotropic_rotation": ("Anisotropic Rotation", 0.0, 1.0),
    "coat_weight": ("Coat Weight", 0.0, 1.0),
    "coat_roughness": ("Coat Roughness", 0.0, 1.0),
    "specular_ior_level": ("Specular IOR Level", 0.0, 1.0),
}
COLOR_INPUTS: dict[str, str] = {"base_color": "Base Color"}

# Rules a whole family keeps. An opaque (diffuse) preset must draw no transmission and no
# metal, whatever its ranges say, and needs a base colour: the pose stage renders it with that
# albedo (display_albedo).
FAMILY_RULES: dict[str, dict[str, tuple[str, ...]]] = {
    "diffuse": {"required": ("base_color",), "zero": ("metallic", "transmission")},
}
OPAQUE_FAMILIES = ("diffuse",)


class ShaderError(ValueError):
    """A preset file or preset name is invalid; the message names the file and the field."""


@dataclass(frozen=True)
class ShaderPreset:
    """One preset: ``family/name`` and its parameter specs (fixed values or ranges)."""

    family: str
    name: str
    description: str
    params: dict

    @property
    def key(self) -> str:
        return f"{self.family}/{self.name}"

    def draw(self, rng: np.random.Generator) -> dict:
        """Draw concrete Principled values; the result is JSON-ready and rounded to 1e-6."""
        values: dict = {"preset": self.key}
        for name in sorted(self.params):
            spec = self.params[name]
            if name in COLOR_INPUTS:
                values[name] = [round(_draw_scalar(ch, rng), 6) for ch in spec]
            else:
                values[name] = round(_draw_scalar(spec, rng), 6)
        return values


def _draw_scalar(spec, rng: np.random.Generator) -> float:
    if isinstance(spec, (list, tuple)):
        return float(rng.uniform(spec[0], spec[1]))
    return float(spec)


def _check_scalar(spec, where: str, lo: float, hi: float) -> None:
    if isinstance(spec, bool) or not isinstance(spec, (int, float, list, tuple)):
        raise ShaderError(f"{where}: expected a number or [lo, hi], got {spec!r}")
    vals = list(spec) if isinstance(spec, (list, tuple)) else [spec]
    if isinstance(spec, (list, tuple)) and (len(vals) != 2 or vals[0] > vals[1]):
        raise ShaderError(f"{where}: expected [lo, hi] with lo <= hi, got {spec!r}")
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise ShaderError(f"{where}: expected values in [{lo}, {hi}], got {spec!r}")


def _check_family_rules(family: str, params: dict, where: str) -> None:
    rules = FAMILY_RULES.get(family, {})
    for name in rules.get("required", ()):
        if name not in params:
            raise ShaderError(f"{where}.params.{name}: a {family} preset needs {name}")
    for name in rules.get("zero", ()):
        spec = params.get(name, 0.0)
        vals = list(spec) if isinstance(spec, (list, tuple)) else [spec]
        if any(v != 0 for v in vals):
            raise ShaderError(f"{where}.params.{name}: a {family} (opaque) preset must have {name} 0, got {spec!r}")


def load_preset_file(path: Path) -> dict[str, ShaderPreset]:
    """Parse and check one preset file; returns ``{family/name: preset}``."""
    try:
        doc = load_yaml(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ShaderError(f"{path}: cannot read shader presets ({exc})") from exc
    if not isinstance(doc, dict) or "family" not in doc or not isinstance(doc.get("presets"), dict):
        raise ShaderError(f"{path}: expected keys 'family' and 'presets' (a mapping)")
    family = str(doc["family"])
    out: dict[str, ShaderPreset] = {}
    for name, body in doc["presets"].items():
        where = f"{path}: presets.{name}"
        if not isinstance(body, dict) or not isinstance(body.get("params"), dict):
            raise ShaderError(f"{where}: expected a mapping with 'params'")
        for pname, spec in body["params"].items():
            if pname in COLOR_INPUTS:
                if not isinstance(spec, (list, tuple)) or len(spec) != 3:
                    raise ShaderError(f"{where}.params.{pname}: expected 3 channels (each a number or [lo, hi])")
                for c, ch in enumerate(spec):
                    _check_scalar(ch, f"{where}.params.{pname}[{c}]", 0.0, 1.0)
            elif pname in PRINCIPLED_INPUTS:
                _, lo, hi = PRINCIPLED_INPUTS[pname]
                _check_scalar(spec, f"{where}.params.{pname}", lo, hi)
            else:
                known = ", ".join(sorted([*PRINCIPLED_INPUTS, *COLOR_INPUTS]))
                raise ShaderError(f"{where}.params.{pname}: unknown parameter (expected one of: {known})")
        _check_family_rules(family, body["params"], where)
        preset = ShaderPreset(family, str(name), str(body.get("description", "")), dict(body["params"]))
        out[preset.key] = preset
    return out


def load_presets(shader_dir: Path | None = None) -> dict[str, ShaderPreset]:
    """All presets of every ``*.yaml`` file in the shader folder, keyed ``family/name``.

    Parsed once per folder and process (planning draws thousands of materials); a file
    changed on disk is picked up through its modification time.
    """
    shader_dir = Path(shader_dir) if shader_dir else DEFAULT_SHADER_DIR
    if not shader_dir.is_dir():
        raise ShaderError(f"{shader_dir}: shader folder not found")
    stamp = tuple((p.name, p.stat().st_mtime_ns) for p in sorted(shader_dir.glob("*.yaml")))
    return dict(_load_presets_cached(str(shader_dir.resolve()), stamp))


@functools.lru_cache(maxsize=16)
def _load_presets_cached(shader_dir: str, _stamp: tuple) -> dict[str, ShaderPreset]:
    shader_dir = Path(shader_dir)
    if not shader_dir.is_dir():
        raise ShaderError(f"{shader_dir}: shader folder not found")
    presets: dict[str, ShaderPreset] = {}
    for path in sorted(shader_dir.glob("*.yaml")):
        presets.update(load_preset_file(path))
    return presets


def principled_inputs(material: dict) -> dict[str, float | tuple]:
    """Map a drawn material to ``{Principled input name: value}`` (colours as RGBA)."""
    out: dict[str, float | tuple] = {}
    for name, value in material.items():
        if name in COLOR_INPUTS:
            out[COLOR_INPUTS[name]] = (*value, 1.0)
        elif name in PRINCIPLED_INPUTS:
            out[PRINCIPLED_INPUTS[name][0]] = value
    return out


def linear_to_srgb(c: float) -> float:
    """The sRGB transfer function (IEC 61966-2-1): what Blender's Standard view transform
    applies to scene-linear values before writing 8-bit PNGs."""
    c = min(max(float(c), 0.0), 1.0)
    return 12.92 * c if c <= 0.0031308 else 1.055 * c ** (1.0 / 2.4) - 0.055


def display_albedo(material: dict | None) -> tuple[float, float, float] | None:
    """The albedo the mesh renderer draws an object with: its drawn base colour, sRGB-encoded,
    for an opaque (diffuse) material; None (the renderer's uniform grey) for anything else.

    Why sRGB: the renderer shades in display values and is compared with 8-bit sRGB images.
    A Lambert surface of linear albedo a under irradiance E shows srgb(a * E), and since the
    sRGB curve is close to a power law, srgb(a * E) ~ srgb(a) * srgb(E): display albedo times
    a display-space shading term, which is what the renderer computes.
    """
    if not material or str(material.get("preset", "")).split("/")[0] not in OPAQUE_FAMILIES:
        return None
    color = material.get("base_color")
    if not isinstance(color, (list, tuple)) or len(color) != 3:
        return None
    return tuple(round(linear_to_srgb(c), 6) for c in color)
