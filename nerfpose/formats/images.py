"""Image files at the format boundary: 8-bit PNG masks/colours, JPEG colours, float32 OpenEXR
depth and 16-bit millimetre PNG depth (the form other tools read)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR
from PIL import Image

# Single-channel EXR files carry their data in "Y", the channel OpenEXR and OpenCV read as a
# grey image, so nerfstudio (cv2.imread with IMREAD_ANYDEPTH) and other readers load depth.
DEPTH_CHANNEL = "Y"


def image_problem(path: str | Path) -> str | None:
    """None when ``path`` opens as an image (EXR header; PIL's header parse and integrity check,
    and for JPEG a decode at 1/8 scale, which verify skips); else a short reason. Cheap: nothing
    is decoded in full. Blender renders an image it cannot load as solid magenta without failing
    the job, so texture folders are checked up front."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".exr":
            with OpenEXR.File(str(path), header_only=True):
                pass
        else:
            with Image.open(path) as im:
                im.verify()
            with Image.open(path) as im:
                if im.format == "JPEG":  # a truncated JPEG passes verify
                    im.draft("RGB", (max(1, im.width // 8), max(1, im.height // 8)))
                    im.load()
    except Exception as exc:  # PIL and OpenEXR raise many types; all mean "not readable"
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".rstrip(": ")
    return None


def write_depth_exr(path: str | Path, depth_m: np.ndarray) -> None:
    """Write an (h, w) planar depth map in metres as a float32 single-channel EXR."""
    depth = np.ascontiguousarray(depth_m, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"{path}: depth must be (h, w), got shape {depth.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {DEPTH_CHANNEL: depth}) as f:
        f.write(str(path))


def read_exr_channels(path: str | Path) -> dict[str, np.ndarray]:
    """All channels of every part of an EXR file, keyed by channel name."""
    out: dict[str, np.ndarray] = {}
    with OpenEXR.File(str(path), separate_channels=True) as f:
        for part in f.parts:
            for name, ch in part.channels.items():
                out[name] = np.array(ch.pixels)
    return out


def read_depth_exr(path: str | Path) -> np.ndarray:
    """Read a depth EXR written by ``write_depth_exr`` (float32, metres)."""
    channels = read_exr_channels(path)
    if DEPTH_CHANNEL not in channels:
        raise ValueError(f"{path}: expected an EXR channel {DEPTH_CHANNEL!r}, found {sorted(channels)}")
    return channels[DEPTH_CHANNEL].astype(np.float32)


#: A millimetre depth PNG value x DEPTH_PNG_M_PER_UNIT = metres. This is nerfstudio's default
#: ``depth_unit_scale_factor`` and the ``integer_depth_scale`` we write for instant-ngp.
DEPTH_PNG_M_PER_UNIT = 1e-3
_UINT16_MAX = 65535


def depth_to_mm_values(depth_m: np.ndarray) -> np.ndarray:
    """uint16 millimetres of a planar depth map (metres), rounded to the nearest millimetre.

    No surface (0, inf, nan) and anything beyond 65.535 m become 0, which every reader of
    integer depth takes as "no depth" (rather than clipping it to a wrong, finite value).
    """
    d = np.asarray(depth_m, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        v = np.rint(d / DEPTH_PNG_M_PER_UNIT)
        ok = np.isfinite(v) & (v > 0) & (v <= _UINT16_MAX)
    return np.where(ok, v, 0).astype(np.uint16)


def write_depth_png_mm(path: str | Path, depth_m: np.ndarray) -> np.ndarray:
    """Planar depth (metres) as a 16-bit greyscale PNG in millimetres; returns the values written."""
    values = depth_to_mm_values(depth_m)
    if values.ndim != 2:
        raise ValueError(f"{path}: depth must be (h, w), got shape {values.shape}")
    Image.fromarray(values).save(path)  # uint16 -> 16-bit greyscale PNG, no metadata chunks
    return values


def read_depth_png_mm(path: str | Path) -> np.ndarray:
    """Metres (float64) from a 16-bit millimetre depth PNG; 0 where there is no depth."""
    with Image.open(path) as im:
        if im.mode not in ("I;16", "I"):
            raise ValueError(f"{path}: expected a 16-bit greyscale depth PNG, found mode {im.mode}")
        return np.asarray(im, dtype=np.float64) * DEPTH_PNG_M_PER_UNIT


#: JPEG quality of colour images written as JPEG (BOP's PBR sets are JPEG; >= 95 keeps
#: glass edges and caustics close to the lossless render).
JPEG_QUALITY = 95


def png_to_jpeg(png_path: str | Path, jpg_path: str | Path, quality: int = JPEG_QUALITY) -> None:
    """Re-encode a colour PNG as a baseline JPEG and delete the PNG.

    Full-resolution chroma (4:4:4, no subsampling): small objects at tens of pixels lose their
    colour edges under 4:2:0. No EXIF or comment is written and Pillow's encoder is
    deterministic, so the same pixels give the same bytes.
    """
    with Image.open(png_path) as im:
        rgb = im.convert("RGB")
    rgb.save(jpg_path, format="JPEG", quality=int(quality), subsampling=0, optimize=False, progressive=False)
    Path(png_path).unlink()


def write_mask_png(path: str | Path, mask: np.ndarray) -> None:
    """A boolean mask as an 8-bit single-channel PNG (255 = object)."""
    Image.fromarray(np.where(mask, 255, 0).astype(np.uint8), mode="L").save(path)


def read_mask_png(path: str | Path) -> np.ndarray:
    """Boolean mask from an 8-bit PNG (any pixel > 127 is set)."""
    return np.asarray(Image.open(path).convert("L")) > 127


def read_rgb(path: str | Path) -> np.ndarray:
    """(h, w, 3) uint8 sRGB image (PNG or JPEG)."""
    return np.asarray(Image.open(path).convert("RGB"))


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_METADATA_CHUNKS = {b"tEXt", b"zTXt", b"iTXt", b"eXIf", b"tIME"}


def strip_png_metadata(path: str | Path) -> None:
    """Drop text, EXIF and time chunks from a PNG in place, leaving the pixels untouched.

    Blender writes render statistics (times) into every PNG; without them the same spec
    gives the same bytes, which the index's checksums and resume logic rely on.
    """
    data = Path(path).read_bytes()
    if not data.startswith(_PNG_SIGNATURE):
        raise ValueError(f"{path}: not a PNG file")
    out, pos = [_PNG_SIGNATURE], len(_PNG_SIGNATURE)
    while pos < len(data):
        length = int.from_bytes(data[pos : pos + 4], "big")
        chunk_type = data[pos + 4 : pos + 8]
        end = pos + 12 + length
        if chunk_type not in _PNG_METADATA_CHUNKS:
            out.append(data[pos:end])
        pos = end
    Path(path).write_bytes(b"".join(out))
