"""The synthetic camera's start-up images, kept on disk by everything they are drawn from.

The lens's undistortion map, the static floor as the camera sees it and the sensor noise images
take most of a world process's start-up (about 0.2, 0.7 and 0.3 s); they depend only on the
calibration, the arena, the seed (for the noise: the state of the camera's generator, stored
after it in the entry), the camera's effects and its supersampling, and on the code and
libraries that draw them.
An entry is a .npy file named by a hash of all of those, the source of the drawing modules and
the numpy and OpenCV versions included, so a change to any of them draws afresh; a file that
does not load is drawn again and replaced. Writes go to a temporary file renamed into place, so
worlds started together never read half an entry.

`NXTFORM_CACHE` names the folder (default `$XDG_CACHE_HOME/nxtform`, else `~/.cache/nxtform`);
`NXTFORM_CACHE=off` draws everything every time. At most `MAX_ENTRIES` entries are kept (the
least recently used go first): a sweep over many seeds does not fill the disk.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ENV_CACHE = "NXTFORM_CACHE"
MAX_ENTRIES = 64
# The modules whose code draws what is cached (their source is part of every key).
_DRAWN_BY = ("hw_mock/camera.py", "nxtform/vision/markers.py", "nxtform/vision/calibration.py")
_ROOT = Path(__file__).resolve().parents[1]


def cache_dir() -> Path | None:
    """The cache's folder, or None when `NXTFORM_CACHE=off`."""
    setting = os.environ.get(ENV_CACHE, "")
    if setting.lower() == "off":
        return None
    if setting:
        return Path(setting)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "nxtform"


@cache
def _code_version() -> str:
    h = hashlib.sha256(f"numpy {np.__version__} opencv {cv2.__version__}".encode())
    for rel in _DRAWN_BY:
        h.update((_ROOT / rel).read_bytes())
    return h.hexdigest()


def entry_key(kind: str, inputs: dict[str, Any]) -> str:
    """A file name for what `inputs` (JSON-able, arrays as lists) draw, by this code."""
    doc = json.dumps({"kind": kind, "inputs": inputs, "code": _code_version()},
                     sort_keys=True, default=_jsonable)
    return f"{kind}-{hashlib.sha256(doc.encode()).hexdigest()[:32]}.npy"


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return {"dtype": str(value.dtype), "shape": value.shape, "bytes": value.tobytes().hex()}
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not part of a cache key: {type(value).__name__}")


def cached(kind: str, inputs: dict[str, Any], make: Callable[[], np.ndarray]) -> np.ndarray:
    """The array `make()` draws from `inputs`: loaded from the cache when it holds it, else
    drawn and stored (a cache that cannot be written is only slower)."""
    folder = cache_dir()
    if folder is None:
        return make()
    path = folder / entry_key(kind, inputs)
    with contextlib.suppress(OSError, ValueError, EOFError):
        array = np.load(path, allow_pickle=False)
        os.utime(path)  # recently used
        return array
    array = make()
    with contextlib.suppress(OSError):
        _store(folder, path, array)
    return array


def _store(folder: Path, path: Path, array: np.ndarray) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".part-", suffix=".npy")
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, array, allow_pickle=False)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    entries = sorted(folder.glob("*.npy"), key=lambda p: p.stat().st_mtime)
    for old in entries[:-MAX_ENTRIES]:
        with contextlib.suppress(OSError):
            old.unlink()
