"""The synthetic camera's start-up images from the disk cache are the images it draws."""

from __future__ import annotations

import numpy as np
import pytest

from hw_mock import camera as camera_mod
from hw_mock import camera_cache
from hw_mock.camera import SyntheticCamera, rng_state_words
from nxtform.config import load_arena, mock_fleet
from nxtform.vision.calibration import default_camera

ARENA = load_arena("configs/arena.yaml")
CALIB = default_camera(image_size=(320, 180), f_px=160.0, tilt_deg=8.0)


def _camera(seed: int = 1) -> SyntheticCamera:
    return SyntheticCamera(CALIB, mock_fleet(2), ARENA, seed=seed)


def _static(cam: SyntheticCamera) -> bytes:
    noise = b"".join(pos.tobytes() + neg.tobytes() for pos, neg in cam._noise)
    return (cam._nmap.tobytes() + cam.background.tobytes() + cam._background_u8.tobytes()
            + noise + rng_state_words(cam.rng).tobytes())


def _frames(cam: SyntheticCamera, count: int = 3) -> list[bytes]:
    """Frames of two moving robots: each crops the noise where the camera's generator says."""
    out = []
    for k in range(count):
        poses = np.array([[1.0 + 0.05 * k, 1.2, 0.1 * k], [2.0, 1.5 - 0.03 * k, 1.0]])
        img, _ = cam.render(poses, k / 30, np.array([[0.3, 0.5], [0.2, -0.4]]))
        out.append(img.tobytes())
    return out


def test_a_camera_from_the_cache_is_the_camera_drawn_afresh(tmp_path, monkeypatch):
    monkeypatch.setenv(camera_cache.ENV_CACHE, "off")
    drawn = _static(_camera())
    monkeypatch.setenv(camera_cache.ENV_CACHE, str(tmp_path))
    assert _static(_camera()) == drawn  # drawn, and stored
    entries = sorted(p.name.split("-")[0] for p in tmp_path.glob("*.npy"))
    assert entries == ["floor", "lens", "noise"]

    def not_drawn(*_: object) -> None:
        raise AssertionError("drawn, not loaded")

    monkeypatch.setattr(camera_mod, "_normalized_map", not_drawn)
    monkeypatch.setattr(SyntheticCamera, "_render_background", not_drawn)
    monkeypatch.setattr(SyntheticCamera, "_draw_noise", not_drawn)
    assert _static(_camera()) == drawn


def test_frames_after_a_start_from_the_cache_are_the_frames_drawn_afresh(tmp_path, monkeypatch):
    monkeypatch.setenv(camera_cache.ENV_CACHE, "off")
    fresh = _frames(_camera())
    monkeypatch.setenv(camera_cache.ENV_CACHE, str(tmp_path))
    assert _frames(_camera()) == fresh  # drawn, and stored
    assert _frames(_camera()) == fresh  # loaded: the generator goes on from the same state
    assert _frames(_camera(seed=2)) != fresh


def test_another_seed_draws_another_floor_on_the_same_lens_map(tmp_path, monkeypatch):
    monkeypatch.setenv(camera_cache.ENV_CACHE, str(tmp_path))
    a, b = _camera(1), _camera(2)
    assert a.background.tobytes() != b.background.tobytes()
    assert len(list(tmp_path.glob("lens-map-*.npy"))) == 1
    assert len(list(tmp_path.glob("floor-view-*.npy"))) == 2


def test_an_entry_that_does_not_load_is_drawn_again_and_replaced(tmp_path, monkeypatch):
    monkeypatch.setenv(camera_cache.ENV_CACHE, str(tmp_path))
    good = _static(_camera())
    for p in tmp_path.glob("*.npy"):
        p.write_bytes(b"not an array")
    assert _static(_camera()) == good
    assert all(np.load(p).nbytes > 0 for p in tmp_path.glob("*.npy"))


def test_the_least_recently_used_entries_go_past_the_limit(tmp_path, monkeypatch):
    monkeypatch.setenv(camera_cache.ENV_CACHE, str(tmp_path))
    monkeypatch.setattr(camera_cache, "MAX_ENTRIES", 2)
    for k in range(3):
        camera_cache.cached("test", {"k": k}, lambda k=k: np.full(4, k))
    kept = sorted(int(np.load(p)[0]) for p in tmp_path.glob("test-*.npy"))
    assert kept == [1, 2]


@pytest.mark.parametrize("value", [{1, 2}, object()])
def test_a_key_takes_only_plain_data(value):
    with pytest.raises(TypeError, match="not part of a cache key"):
        camera_cache.entry_key("test", {"x": value})
