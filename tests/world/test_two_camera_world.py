"""A world that sees a longer floor with two cameras: each camera its own calibration and its
own frame ring, every frame of both on the one grid of the world's clock (held time), each
drawing a robot where its own calibration puts it; a world without cameras.json is unchanged."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hw_mock.lockstep import Stepper
from hw_mock.process import WorldOptions, WorldProcess
from nxtform.config import ArenaConfig, mock_fleet
from nxtform.errors import ConfigError
from nxtform.scenario.wire import WorldScenario
from nxtform.scenario.world_file_cameras import (
    RINGS_FILE,
    WorldCamera,
    read_camera_rings,
    read_world_cameras,
    write_world_cameras,
)
from nxtform.vision.aruco import MarkerDetector
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.frame_bus import FrameBusReader
from nxtform.vision.fusion_floor import footprint, row_of_cameras

FLOOR = ArenaConfig(0.0, 0.0, 8.0, 3.0)
# r1 seen by camera a only, r2 in the overlap (both), r3 by camera b only
STARTS = np.array([[1.5, 1.5, 0.0], [4.0, 1.2, 1.0], [6.5, 1.8, -2.0]])


def two_camera_world(tmp_path, held: bool = True) -> WorldProcess:
    cams = []
    for name, calib in zip(("a", "b"), row_of_cameras(FLOOR, 2), strict=True):
        calib.save(tmp_path / f"camera-{name}.yaml")
        cams.append(WorldCamera(name, tmp_path / f"camera-{name}.yaml"))
    write_world_cameras(tmp_path, cams)
    sc = WorldScenario("two cameras", mock_fleet(3), FLOOR, STARTS, seed=3)
    o = WorldOptions(sc, tmp_path / "unused.yaml", 30.0, 0.002, tmp_path, None, 1.0,
                     clock_start_ns=0, held=held)
    return WorldProcess(o)


def test_the_row_of_cameras_overlaps_and_covers_the_floor():
    a, b = (footprint(c, 0.12, 20) for c in row_of_cameras(FLOOR, 2))
    assert a[0] < FLOOR.x_min and b[2] > FLOOR.x_max  # the floor's ends in view
    assert b[0] < a[2] - 1.0  # more than a metre seen by both
    assert a[0] < STARTS[0, 0] < b[0] and b[0] < STARTS[1, 0] < a[2] < STARTS[2, 0]


def test_two_cameras_draw_each_frame_on_one_grid_each_by_its_own_calibration(tmp_path):
    wp = two_camera_world(tmp_path)
    try:
        assert [c.name for c in read_world_cameras(tmp_path)] == ["a", "b"]
        wp.start()
        rings = read_camera_rings(tmp_path)
        assert list(rings) == ["a", "b"] and rings["a"].shm == wp.bus.name
        stepper = Stepper(wp, 6_000_000)
        stepper.begin()
        readers = {n: FrameBusReader(r.shm) for n, r in rings.items()}
        detector = MarkerDetector()
        seen = {}
        for _ in range(3):
            stepper.advance(stepper.next_publication_ns(), {}, [])
            frames = {n: rd.read(1.0) for n, rd in readers.items()}
            assert frames["a"] is not None and frames["b"] is not None
            assert frames["a"].index == frames["b"].index  # the same frame of the grid
            assert frames["a"].t_capture == frames["b"].t_capture
            assert not np.array_equal(frames["a"].image, frames["b"].image)
            for n, f in frames.items():
                calib = CameraCalibration.load(rings[n].calibration)
                det = detector.detect(f.image)
                seen[n] = sorted(int(i) for i in det.ids)
                truth = wp.world.pose_at(f.t_capture)
                for mid in det.ids:  # each marker where this camera's calibration puts it
                    k = int(mid) - 1
                    centre = calib.project(np.array([[*truth[k, :2], 0.12]]))[0]
                    got = det.corners[np.flatnonzero(det.ids == mid)[0]].mean(axis=0)
                    assert np.linalg.norm(got - centre) < 1.0
        assert seen == {"a": [1, 2], "b": [2, 3]}
        status = wp.status()
        assert status["cameras"] == {n: r.shm for n, r in rings.items()}
        for rd in readers.values():
            rd.close()
        stepper.end()
    finally:
        wp.close()
    assert not (tmp_path / RINGS_FILE).exists()


def test_a_world_without_cameras_json_has_one_camera_and_writes_no_rings(tmp_path):
    calib = row_of_cameras(ArenaConfig(0.0, 0.0, 4.0, 3.0), 1)[0]
    calib.save(tmp_path / "camera.yaml")
    sc = WorldScenario("one", mock_fleet(1), ArenaConfig(0.0, 0.0, 4.0, 3.0),
                       np.array([[2.0, 1.5, 0.0]]), seed=1)
    wp = WorldProcess(WorldOptions(sc, tmp_path / "camera.yaml", 30.0, 0.002, tmp_path, None,
                                   1.0, clock_start_ns=0, held=True))
    try:
        assert wp.extra_cameras == [] and "publish_frame" not in vars(wp)
        wp.start()
        assert not (tmp_path / RINGS_FILE).exists() and "cameras" not in wp.status()
    finally:
        wp.close()


@pytest.mark.parametrize("doc", [{"version": 1, "cameras": [{"name": "a"}]},
                                 {"version": 1, "cameras": [
                                     {"name": "a/b", "calibration": "x"},
                                     {"name": "c", "calibration": "y"}]},
                                 {"version": 2, "cameras": []}])
def test_a_bad_cameras_file_is_one_line_naming_it(tmp_path, doc):
    (tmp_path / "cameras.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"cameras\.json"):
        read_world_cameras(tmp_path)


def test_a_world_process_started_on_a_folder_with_cameras_json_draws_both(tmp_path):
    """The world as nxtform starts it (`python -m hw_mock`, free-running): cameras.json in its
    run folder is enough; both rings fill, on the same frame indices and capture times."""
    from nxtform.simlink.world import start_world, stop_world, world_request

    wp_cams = []
    for name, calib in zip(("a", "b"), row_of_cameras(FLOOR, 2), strict=True):
        calib.save(tmp_path / f"camera-{name}.yaml")
        wp_cams.append(WorldCamera(name, tmp_path / f"camera-{name}.yaml"))
    write_world_cameras(tmp_path, wp_cams)
    sc = WorldScenario("two cameras", mock_fleet(3), FLOOR, STARTS, seed=3)
    proc, info = start_world(sc, tmp_path, tmp_path / "camera-a.yaml", linger_s=2.0)
    try:
        rings = read_camera_rings(tmp_path)
        assert info.shm == rings["a"].shm and world_request(info, {"cmd": "status"})[
            "cameras"] == {n: r.shm for n, r in rings.items()}
        readers = [FrameBusReader(rings[n].shm) for n in ("a", "b")]
        fa = readers[0].read(5.0)
        assert fa is not None
        fb = readers[1].read(5.0)
        while fb is not None and fb.index < fa.index:
            fb = readers[1].read(1.0)
        assert fb is not None and fb.index >= fa.index
        if fb.index == fa.index:
            assert fb.t_capture == fa.t_capture
        assert (fb.t_capture - fa.t_capture) * info.fps == pytest.approx(fb.index - fa.index)
        for rd in readers:
            rd.close()
    finally:
        stop_world(proc)
    assert not (tmp_path / RINGS_FILE).exists()
