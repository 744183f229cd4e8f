"""A fly run that fails half-way says, last, where its output so far went: Ctrl-C, a world that
dies under it, bad input found once the run's folder exists. The telemetry so far is there."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from support import finish, start_test_world, wait_for

from nxtform.cli import main
from nxtform.simlink.world import stop_world

ROOT = Path(__file__).resolve().parents[2]


def env_without_world() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "NXTFORM_WORLD"}


def telemetry_rows(out: Path) -> int:
    csv = out / "telemetry.csv"
    return csv.read_text().count("\n") - 1 if csv.exists() else -1


def assert_says_where_output_went(line: str, out: Path, prefix: str = "nxtform fly: ") -> None:
    """`line` names the run's folder and lists files that are there, telemetry.csv and
    summary.json among them."""
    head = f"{prefix}the run's output so far is in {out}/ ("
    assert line.startswith(head) and line.endswith(")"), line
    files = line[len(head):-1].split(", ")
    assert "telemetry.csv" in files and "summary.json" in files, line
    assert all((out / name).is_file() for name in files), line


def start_fly(out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--quiet", "--duration", "60",
         "--out", str(out), *extra],
        cwd=ROOT, env=env_without_world(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)


def wait_rows(proc: subprocess.Popen[str], out: Path, rows: int) -> None:
    """Until the run has written `rows` telemetry rows (bounded), the process still running."""
    def flying() -> bool:
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        return telemetry_rows(out) >= rows

    assert wait_for(flying, timeout=90.0, step=0.05), "the run did not start flying"


def test_ctrl_c_says_where_the_telemetry_went(tmp_path):
    out = tmp_path / "run"
    proc = start_fly(out, "--sim", "direct")
    try:
        wait_rows(proc, out, 4 * 10)
        proc.send_signal(signal.SIGINT)
        code, err = finish(proc, 60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    lines = err.strip().splitlines()
    assert code == 130, err[-2000:]
    assert lines[-2] == "nxtform fly: interrupted"
    assert_says_where_output_went(lines[-1], out)
    assert telemetry_rows(out) >= 4 * 10
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"


@pytest.mark.slow
def test_a_world_that_dies_under_the_run_says_where_the_telemetry_went(tmp_path):
    out = tmp_path / "run"
    proc = start_fly(out, "--fast")
    try:
        wait_rows(proc, out, 4 * 30)
        world_pid = json.loads((out / "world.json").read_text())["pid"]
        os.kill(world_pid, signal.SIGKILL)
        code, err = finish(proc, 120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    lines = err.strip().splitlines()
    assert code == 1, err[-2000:]
    assert "Traceback" not in err
    assert_says_where_output_went(lines[-1], out)
    assert telemetry_rows(out) >= 4 * 30
    assert json.loads((out / "summary.json").read_text())["status"] != "completed"


@pytest.mark.slow
def test_bad_input_found_half_way_says_where_the_telemetry_went(tmp_path, capsys,
                                                                 monkeypatch):
    """A running world of 2 robots flown with a team of 3: the third's brick is not there,
    found once the run's folder and telemetry exist; one line says so and where they are."""
    proc, _ = start_test_world(tmp_path / "world", robots=2, seed=1)
    try:
        monkeypatch.chdir(ROOT)
        monkeypatch.setenv("NXTFORM_WORLD", str(tmp_path / "world" / "world.json"))
        out = tmp_path / "run"
        code = main(["fly", "--dry-run", "--robots", "3", "--duration", "5", "--quiet",
                     "--out", str(out)])
    finally:
        stop_world(proc)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    cause = "robot r3: the running world has no brick mock:r3 (it has r1, r2); "
    assert_says_where_output_went(err[-1], out, f"nxtform fly: error: {cause}")
    assert (out / "telemetry.csv").read_text().startswith("t,robot,")
    assert json.loads((out / "summary.json").read_text())["status"].startswith("failed: ")


def test_a_camera_that_is_not_there_says_so_and_where_the_run_went(tmp_path, capsys,
                                                                   monkeypatch):
    """On hardware the camera device opens once the run's folder exists: a device index with
    no camera behind it is one line naming it, exit 2, and where the telemetry's header is."""
    monkeypatch.chdir(ROOT)
    monkeypatch.delenv("NXTFORM_WORLD", raising=False)
    monkeypatch.setenv("NXTFORM_CAMERA_INDEX", "99")
    out = tmp_path / "run"
    code = main(["fly", "--duration", "1", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    cause = "no camera at index 99 (cannot open the device); "
    assert_says_where_output_went(err[-1], out, f"nxtform fly: error: {cause}")
