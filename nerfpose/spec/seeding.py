"""Seed derivation: one root seed per manifest; every consumer derives its own stream.

A derived seed depends only on the root seed and a stable key (a job id, "material/<obj id>"),
never on list order or time, so adding an object does not reshuffle the others.
"""

from __future__ import annotations

import hashlib

import numpy as np


def derive_seed(root_seed: int, *keys: str | int) -> int:
    """A 63-bit seed from the root seed and a path of stable keys (seed 0 is valid)."""
    text = "/".join([str(int(root_seed))] + [str(k) for k in keys])
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") & (2**63 - 1)


def rng_for(root_seed: int, *keys: str | int) -> np.random.Generator:
    """A numpy Generator for one consumer; pass it explicitly, never store it globally."""
    return np.random.default_rng(derive_seed(root_seed, *keys))


def cycles_seed(seed: int) -> int:
    """Cycles' seed property is a signed 32-bit int; fold a derived seed into [0, 2^31)."""
    return int(seed % (2**31))
