"""Which capture a NeRF was trained on: the SHA-256 of the capture files that identify it.

Kept apart from checkpoint.py (which needs torch) so the farm side of ``nerf train-all`` can use
it without loading torch.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

#: Capture files whose SHA-256 a trained checkpoint records under ``meta["capture_sha256"]``, so
#: a consumer (the pose stage) can check a checkpoint against the capture the dataset index
#: lists now (a rebuilt or different capture has other cameras, spec hash or seed).
CAPTURE_ID_FILES = ("transforms.json", "capture.json")


def capture_fingerprint(capture_root: str | Path) -> dict[str, str]:
    """``{file name: sha256}`` of a capture folder's CAPTURE_ID_FILES (the index's digests)."""
    return {name: hashlib.sha256((Path(capture_root) / name).read_bytes()).hexdigest() for name in CAPTURE_ID_FILES}
