"""End-to-end dry runs of `nxtform fly`: the issue's figures, and bad input with exit code 2."""

import json
import subprocess
import sys

import pytest

from nxtform.cli import main
from nxtform.vision.calibration import default_camera


def fly(tmp_path, *extra):
    out = tmp_path / "run"
    code = main(["fly", "--dry-run", "--sim", "direct", "--fast", "--quiet", "--out", str(out),
                 *extra])
    return code, out


@pytest.mark.slow
@pytest.mark.parametrize("formation", ["wedge", "column", "row"])
def test_formation_holds_on_circle_with_noise_delay_and_motors(tmp_path, formation):
    code, out = fly(tmp_path, "--formation", formation, "--robots", "4", "--path", "circle",
                    "--duration", "60", "--seed", "1")
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["formation_rms_m"] < 0.02
    assert s["collisions"] == 0
    assert s["settled"] and s["settle_time_s"] < 20
    assert s["ticks"] == 1801 and s["deadline_misses"] == 0
    for key in ("formation_max_m", "min_pair_distance_m", "loop_rate_hz", "tick_p99_ms"):
        assert key in s
    rows = (out / "telemetry.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 * 1801
    assert (out / "trajectories.png").stat().st_size > 10_000


def test_short_figure8_and_baseline_controller(tmp_path):
    code, out = fly(tmp_path, "--path", "figure8", "--duration", "8", "--controller", "pursuit")
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["controller"] == "pursuit" and s["ticks"] == 241


def test_waypoint_path_file(tmp_path):
    path = tmp_path / "square.yaml"
    path.write_text(
        "kind: waypoints\nspeed_mps: 0.1\ncorner_radius_m: 0.4\nloop: true\n"
        "points: [[1, 1], [3, 1], [3, 2], [1, 2]]\n"
    )
    code, _ = fly(tmp_path, "--path", str(path), "--duration", "5", "--robots", "2",
                    "--formation", "column")
    assert code == 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--formation", "blob"], "--formation: expected one of column, row"),
        (["--path", "spiral"], "--path: expected one of circle, line, figure8 or a YAML file"),
        (["--robots", "0"], "--robots: expected robots, a whole number from 1 to 100, got '0'"),
        (["--duration", "-1"], "--duration: expected seconds > 0"),
    ],
)
def test_bad_input_one_line_exit_2(tmp_path, capsys, args, message):
    code, _ = fly(tmp_path, *args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and message in err[0]


def test_bad_yaml_names_file_and_key(tmp_path, capsys):
    formations = tmp_path / "formations.yaml"
    formations.write_text("formations:\n  wedge: {kind: wedge, spacing_m: -1}\n")
    code, _ = fly(tmp_path, "--formations", str(formations))
    err = capsys.readouterr().err.strip()
    assert code == 2
    key = "formations.wedge.spacing_m"
    assert f"{formations}: {key}: expected a number > 0 and <= 10, got -1" in err


def test_bad_path_file_names_key(tmp_path, capsys):
    path = tmp_path / "p.yaml"
    path.write_text("kind: circle\ncentre: [1, 1]\nradius_m: 0.5\nspeed: 0.1\n")
    code, _ = fly(tmp_path, "--path", str(path))
    assert code == 2
    assert "p.yaml: speed: unknown key" in capsys.readouterr().err


def test_unknown_option_exits_2():
    proc = subprocess.run(
        [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--formaton", "wedge"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2 and "unrecognized arguments: --formaton" in proc.stderr


def test_too_tight_formation_is_refused(tmp_path, capsys):
    formations = tmp_path / "f.yaml"
    formations.write_text("formations:\n  wedge: {kind: wedge, spacing_m: 0.05}\n")
    code, _ = fly(tmp_path, "--formations", str(formations))
    assert code == 2 and "slots 0.07 m apart, expected at least 0.18 m" in capsys.readouterr().err


def test_a_dry_run_beyond_the_fleet_file_flies_the_extra_robots_on_the_nominal_motor(
        tmp_path):
    # configs/fleet.yaml has 6 robots and calibration/motors.yaml their motors: a 7th robot is a
    # simulated one, which no calibration knows.
    # A process of its own, as a user runs it: the whole loop raises its threads' priority.
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "nxtform", "fly", "--dry-run", "--fast",
                           "--robots", "7", "--duration", "1", "--quiet", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    err = proc.stderr
    assert proc.returncode == 0, err
    assert "calibration/motors.yaml has no entry for r7: the nominal motor for it" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["robots"] == 7
    # every robot starts on the floor in the camera's view, and is seen
    assert s["never_seen"] == [], s


def test_robots_the_camera_never_sees_count_against_the_run(tmp_path):
    """A camera that sees only a patch of the floor: the robots it never measured are named,
    and the run is not settled (its figures are over the robots it saw)."""
    camera = tmp_path / "corner.yaml"
    default_camera(arena_centre=(2.0, 0.67), height_m=0.7).save(camera)  # over r1's start
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "nxtform", "fly", "--dry-run", "--fast",
                           "--robots", "4", "--duration", "1", "--camera", str(camera),
                           "--quiet", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    named = s["never_seen"]
    assert named and len(named) < 4 and not s["settled"], s
    assert f"never seen by the camera: {', '.join(named)}" in proc.stdout
    assert s["camera"]["unseen_robot_ticks"] >= len(named) * s["ticks"]
