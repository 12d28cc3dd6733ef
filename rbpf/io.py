"""Files that are either complete or absent: atomic writes and loads that name the file they fail on.

A reader never sees a half-written artefact: each writer writes a temporary file beside the target, flushes it
to disk and renames it over the target (``os.replace`` is atomic on POSIX), so a kill leaves the old file or
the new one, never a truncated one.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

__all__ = ["atomic_path", "write_text", "write_json", "json_safe", "save_torch", "load_torch", "CorruptFileError"]


class CorruptFileError(ValueError):
    """A file exists but cannot be read (truncated, or not the expected format)."""


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``, on failure removed.

    Example: ``with atomic_path(p) as tmp: np.savez(tmp, ...)`` (writers that append a suffix are not
    supported: give them an open file instead).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        with tmp.open("rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | Path, value, indent: int = 2) -> Path:
    """Write ``value`` as JSON to ``path`` atomically."""
    return write_text(path, json.dumps(value, indent=indent))


def save_torch(obj, path: str | Path) -> Path:
    """``torch.save`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)
    return Path(path)


def _zip_format(path: Path) -> bool:
    """Whether ``path`` starts like a zip archive (``torch.save``'s format since torch 1.6, the one it can map)."""
    with path.open("rb") as f:
        return f.read(4) == b"PK\x03\x04"


def load_torch(path: str | Path, what: str, mmap: bool = False):
    """``torch.load`` (CPU) of ``path``, or a one-line :class:`CorruptFileError` naming it and ``what`` it held.
    ``mmap``: map the tensors' storage instead of reading it (a caller that reads metadata, shapes or a few
    tensors of a large file: a `paper` training checkpoint of 239 MB loads in 0.01 s instead of 0.07–0.15 s from
    the page cache, more from a cold disk); torch maps only its zip format, so a file in another (an older
    ``torch.save`` format, an empty file) is read as without it.

    Raises:
        FileNotFoundError: no file at ``path``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=False, mmap=mmap and _zip_format(path))
    except Exception as err:  # truncated zip, wrong format, unpickling error: all mean "unreadable"
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CorruptFileError(f"{path} is not a readable {what} (truncated or corrupt: {reason}); "
                               "delete it and rebuild it") from None


def json_safe(value):
    """``value`` with numpy scalars made Python numbers and non-finite floats made None (strict JSON), through
    dicts, lists and tuples."""
    import math

    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:  # numpy / torch scalars
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
