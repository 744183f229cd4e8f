"""The cameras of a world that sees its floor with more than one, and where their frames go.

Two small files in the world's run folder, beside scenario.json and world.json (whose formats
stay as they are, so a one-camera world and its readers are untouched):
- `cameras.json`, written by whoever starts the world: each camera's name and calibration file
  (its own intrinsics and its own pose on the shared floor frame). A world whose folder has one
  draws every camera listed, on the one frame grid of its clock; without it, the one camera of
  its `--camera` option, exactly as before.
- `camera_rings.json`, written by the world once it runs (before world.json): each camera's
  frame ring (shared-memory name), image size and calibration file.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nxtform.errors import ConfigError

CAMERAS_FILE = "cameras.json"
RINGS_FILE = "camera_rings.json"
VERSION = 1
CAMERA_NAME = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


@dataclass(frozen=True)
class WorldCamera:
    """One camera of the floor: its name (a key expression's chunk) and calibration file."""

    name: str
    calibration: Path


@dataclass(frozen=True)
class CameraRing:
    """Where a running world puts one camera's frames."""

    name: str
    shm: str
    image_size: tuple[int, int]
    calibration: Path


def write_world_cameras(run_dir: Path, cameras: list[WorldCamera]) -> Path:
    """`run_dir`/cameras.json for a world about to start there (calibrations made absolute)."""
    names = [c.name for c in cameras]
    if len(cameras) < 2 or len(set(names)) != len(names):
        raise ValueError(f"expected two or more cameras with distinct names, got {names}")
    doc = {"version": VERSION, "cameras": [
        {"name": c.name, "calibration": str(Path(c.calibration).resolve())} for c in cameras]}
    return _write(run_dir / CAMERAS_FILE, doc)


def read_world_cameras(run_dir: Path) -> tuple[WorldCamera, ...]:
    """The cameras of `run_dir`/cameras.json, () when there is none (one camera)."""
    path = run_dir / CAMERAS_FILE
    if not path.exists():
        return ()
    return read_cameras_file(path)


def read_cameras_file(path: Path) -> tuple[WorldCamera, ...]:
    """The cameras of a cameras file (`cameras.json`'s format, e.g. `python -m hw_mock
    --cameras FILE`); a calibration given relative is relative to the file's folder, and must
    be there."""
    doc = _read(path, "a cameras file")
    try:
        cams = tuple(WorldCamera(str(c["name"]), path.parent / Path(c["calibration"]))
                     for c in doc["cameras"])
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"{path}: expected {{'version': 1, 'cameras': [{{'name', "
                          f"'calibration'}}, ...]}}: {type(exc).__name__}: {exc}") from None
    names = [c.name for c in cams]
    bad = [n for n in names if not CAMERA_NAME.match(n)]
    if len(cams) < 2 or len(set(names)) != len(names) or bad:
        raise ConfigError(f"{path}: cameras: expected two or more distinct names of letters, "
                          f"digits, '_' or '-', got {names}")
    for c in cams:
        if not c.calibration.is_file():
            raise ConfigError(f"{path}: camera {c.name}: calibration {c.calibration}: file not "
                              "found (expected a camera calibration file)")
    return cams


def write_camera_rings(run_dir: Path, rings: list[CameraRing]) -> Path:
    doc = {"version": VERSION, "rings": [
        {"name": r.name, "shm": r.shm, "image_size": list(r.image_size),
         "calibration": str(r.calibration)} for r in rings]}
    return _write(run_dir / RINGS_FILE, doc)


def read_camera_rings(path: Path) -> dict[str, CameraRing]:
    """Camera name -> its ring, from a camera_rings.json (or the folder that holds one)."""
    p = path / RINGS_FILE if path.is_dir() else path
    doc = _read(p, "a camera_rings.json")
    try:
        rings = [CameraRing(str(r["name"]), str(r["shm"]),
                            (int(r["image_size"][0]), int(r["image_size"][1])),
                            Path(r["calibration"])) for r in doc["rings"]]
    except (KeyError, TypeError, IndexError, ValueError) as exc:
        raise ConfigError(f"{p}: expected a camera_rings.json: {type(exc).__name__}: "
                          f"{exc}") from None
    return {r.name: r for r in rings}


def _write(path: Path, doc: dict[str, Any]) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def _read(path: Path, what: str) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found (expected {what})") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: expected {what}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("version") != VERSION:
        raise ConfigError(f"{path}: expected {what} of version {VERSION}")
    return doc
