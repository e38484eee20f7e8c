"""Exposure of the scene images: pixel statistics and the metering rule (pure numpy).

A scene job renders a quick low-sample metering pass of its views (linear scene-referred
RGB), and for each view picks the film exposure (in stops, Blender's
``view_settings.exposure``) that brings the image's mean 8-bit value to a target while at
most a given fraction of pixels saturates. Why per view: the lights, the floor's albedo
and how much of a bright floor or a dark shadow a view sees all vary per scene and per
view; one fixed exposure blew out 26 % of the pixels of the default build.

The same definitions (``saturated_fraction``, ``black_fraction``, ``mean_value``) are what
``nerfpose dataset stats`` reports on the written images, so the rule and the check agree.
"""

from __future__ import annotations

import numpy as np

SATURATED_U8 = 254  # a pixel is saturated when any channel is at or above this 8-bit value
BLACK_U8 = 2  # a pixel is black when every channel is at or below this 8-bit value
_BISECT_STEPS = 40


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear RGB -> display sRGB in [0, 1] (the piecewise sRGB curve of Blender's ``Standard`` view)."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def to_u8(linear: np.ndarray, stops: float) -> np.ndarray:
    """The 8-bit values (as floats, before rounding) an image gets at ``stops`` of exposure."""
    return srgb_encode(np.asarray(linear, dtype=np.float64) * 2.0 ** stops) * 255.0


def saturated_fraction(rgb_u8: np.ndarray) -> float:
    """Fraction of pixels with any channel >= 254 (``rgb_u8``: H x W x 3 values 0..255)."""
    return float((np.asarray(rgb_u8)[..., :3] >= SATURATED_U8 - 0.5).any(axis=-1).mean())


def black_fraction(rgb_u8: np.ndarray) -> float:
    """Fraction of pixels with every channel <= 2."""
    return float((np.asarray(rgb_u8)[..., :3] <= BLACK_U8 + 0.5).all(axis=-1).mean())


def mean_value(rgb_u8: np.ndarray) -> float:
    """Mean 8-bit value over every pixel and channel (what "mean pixel value" means here)."""
    return float(np.asarray(rgb_u8, dtype=np.float64)[..., :3].mean())


def mean_luma(rgb_u8: np.ndarray) -> float:
    """Mean Rec. 709 luma of the 8-bit (display-encoded) values."""
    a = np.asarray(rgb_u8, dtype=np.float64)
    return float((a[..., 0] * 0.2126 + a[..., 1] * 0.7152 + a[..., 2] * 0.0722).mean())


def _bisect(predicate, lo: float, hi: float) -> float:
    """The largest x in [lo, hi] with predicate(x) true, for a predicate true below and false above."""
    if not predicate(lo):
        return lo
    if predicate(hi):
        return hi
    for _ in range(_BISECT_STEPS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if predicate(mid) else (lo, mid)
    return lo


def choose_exposure(linear: np.ndarray, target_mean: float, max_saturated: float,
                    stops_range: tuple[float, float], min_mean: float = 0.0) -> dict:
    """The exposure (stops) of one view from its metering render (H x W x 3 linear RGB).

    The mean value and the saturated fraction both grow with exposure, so each bound is a
    bisection: the exposure whose mean 8-bit value is ``target_mean``, lowered if needed so
    that at most ``max_saturated`` of the pixels saturate, but not below the exposure whose
    mean is ``min_mean`` (a view full of glare stays readable rather than going dark), all
    clamped to ``stops_range``. Returns the stops, which bound set them, and what the
    metering image predicts at them.
    """
    lin = np.asarray(linear, dtype=np.float64)[..., :3]
    lo, hi = stops_range
    by_mean = _bisect(lambda e: mean_value(to_u8(lin, e)) <= target_mean, lo, hi)
    by_saturation = _bisect(lambda e: saturated_fraction(to_u8(lin, e)) <= max_saturated, lo, hi)
    floor = _bisect(lambda e: mean_value(to_u8(lin, e)) <= min_mean, lo, hi) if min_mean > 0 else lo
    stops = max(min(by_mean, by_saturation), floor)
    limited_by = "mean" if stops == by_mean else "saturation" if stops == by_saturation else "min_mean"
    u8 = to_u8(lin, stops)
    return {"stops": round(float(stops), 6), "limited_by": limited_by,
            "predicted_mean": round(mean_value(u8), 3), "predicted_saturated": round(saturated_fraction(u8), 6)}
