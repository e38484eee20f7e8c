"""The dataset index (``<root>/dataset.json``) as the single entry point for training consumers.

Consumers never glob the output folder: they ask the index which files exist and check each
file they read against the size and SHA-256 the index recorded (DESIGN §4). A file that is
missing, unlisted or changed raises :class:`DatasetFileError` naming the file, the index and
what differs. Checking is done once, when a dataset is constructed, never per epoch.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable
from ..farm.hashing import sha256_file

INDEX_NAME = "dataset.json"


class DatasetError(ValueError):
    """The dataset index is missing, malformed, or lacks what was asked for."""


class DatasetFileError(DatasetError):
    """A file named in the index is missing on disk, not listed, or changed since indexing."""


@dataclass(frozen=True)
class IndexedFile:
    """One ``files[]`` entry: ``path`` relative to the dataset root, ``size`` in bytes, ``sha256``."""

    path: str
    size: int
    sha256: str


class DatasetIndex:
    """A loaded ``dataset.json``.

    ``root`` is the dataset folder; every path handed in or out is relative to it (POSIX
    separators, as written by the builder).
    """

    def __init__(self, root: Path, data: dict):
        self.root = root
        self.data = data
        self.index_path = root / INDEX_NAME
        try:
            self.files = {f["path"]: IndexedFile(f["path"], int(f["size"]), str(f["sha256"])) for f in data["files"]}
            self.objects = {int(o["id"]): o for o in data["objects"]}
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{self.index_path}: malformed index, expected 'files' [{{path, size, sha256}}] "
                               f"and 'objects' [{{id, ...}}] ({exc!r})") from exc

    @classmethod
    def load(cls, root: str | Path) -> "DatasetIndex":
        """Read the index of a dataset folder (or of the ``dataset.json`` path itself)."""
        root = Path(root)
        if root.name == INDEX_NAME:
            root = root.parent
        path = root / INDEX_NAME
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError as exc:
            raise DatasetError(f"{path}: no dataset index here (build the dataset first: nerfpose dataset build)") from exc
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{path}: cannot read the dataset index ({exc})") from exc
        return cls(root.resolve(), data)

    # -- objects ---------------------------------------------------------------------------

    def object(self, object_id: int) -> dict:
        """The ``objects[]`` entry of ``object_id``."""
        try:
            return self.objects[int(object_id)]
        except KeyError:
            raise DatasetError(f"{self.index_path}: no object with id {object_id} (objects: {sorted(self.objects)})") from None

    def capture_folder(self, object_id: int) -> str:
        """Relative folder of the object's NeRF capture; error if the capture was not built."""
        obj = self.object(object_id)
        cap = obj.get("capture")
        if not cap:
            raise DatasetError(f"{self.index_path}: object {object_id} has no complete capture "
                               f"(its capture job failed or was not run)")
        return str(cap)

    # -- files -----------------------------------------------------------------------------

    def listed(self, rel_path: str) -> bool:
        return rel_path in self.files

    def list_under(self, folder: str) -> list[str]:
        """Listed files under a relative folder, sorted."""
        prefix = folder.rstrip("/") + "/"
        return sorted(p for p in self.files if p.startswith(prefix))

    def verify(self, rel_path: str, hash_check: bool = True) -> Path:
        """Check one file against the index; returns its absolute path.

        Raises DatasetFileError when the index does not list the file, when it is missing on
        disk, or when its size or SHA-256 differ from the recorded ones.
        """
        entry = self.files.get(rel_path)
        if entry is None:
            raise DatasetFileError(f"{rel_path}: not listed in {self.index_path} (is it from another build?)")
        path = self.root / rel_path
        if not path.is_file():
            raise DatasetFileError(f"{path}: listed in {self.index_path} but missing on disk")
        size = path.stat().st_size
        if size != entry.size:
            raise DatasetFileError(f"{path}: changed since {self.index_path} was written "
                                   f"(size {size} bytes, index says {entry.size})")
        if hash_check:
            digest = sha256_file(path)
            if digest != entry.sha256:
                raise DatasetFileError(f"{path}: changed since {self.index_path} was written "
                                       f"(sha256 {digest[:12]}…, index says {entry.sha256[:12]}…)")
        return path

    def verify_all(self, rel_paths: Iterable[str], hash_check: bool = True) -> list[Path]:
        """``verify`` for many files, in order."""
        return [self.verify(p, hash_check) for p in rel_paths]

    def relative(self, path: str | Path) -> str:
        """A path under the root as the index spells it (relative, POSIX)."""
        return Path(path).resolve().relative_to(self.root).as_posix()
