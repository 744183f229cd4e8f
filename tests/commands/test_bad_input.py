"""Bad input to every command (fly, track, record, markers, bricks, world) ends in one line
`nxtform <cmd>: error: ...` naming the file, option, device or port and what was expected, with
exit code 2: never a traceback, and nothing started or written on the way.

Each case runs `nxtform.cli.main` in process from the repository's root (the defaults are
paths relative to it); only the privileged port needs a process of its own (a user's).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from nxtform.cli import main

ROOT = Path(__file__).resolve().parents[2]

FLY_DIRECT = ["fly", "--dry-run", "--sim", "direct", "--fast", "--quiet", "--duration", "1",
              "--out", "{run}"]
FLY_FULL = ["fly", "--dry-run", "--fast", "--quiet", "--duration", "1", "--out", "{run}"]
FLY_HARDWARE = ["fly", "--quiet", "--duration", "1", "--out", "{run}"]
RECORD = ["record", "--synthetic", "--frames", "1"]

CASES = [
    # fly: the files it reads
    ([*FLY_DIRECT, "--fleet", "{dir}"], "{dir}: is a folder, expected a YAML file"),
    ([*FLY_DIRECT, "--fleet", "{empty}"], "{empty}: robots: expected this key"),
    ([*FLY_DIRECT, "--fleet", "{list}"], "{list}: <top level>: expected a mapping, got list"),
    ([*FLY_DIRECT, "--arena", "{missing}"], "{missing}: file not found"),
    ([*FLY_DIRECT, "--formations", "{list}"], "{list}: <top level>: expected a mapping"),
    ([*FLY_DIRECT, "--mission", "{dir}"], "--mission {dir}: expected a file, got a folder"),
    ([*FLY_DIRECT, "--mission", "{missing}"], "{missing}: file not found"),
    ([*FLY_DIRECT, "--path", "{list}"], "{list}: <top level>: expected a mapping, got list"),
    ([*FLY_DIRECT, "--formation", "blob"], "--formation: expected one of column, row"),
    ([*FLY_FULL, "--camera", "{video}"],
     "{video}: expected a camera calibration (the YAML `nxtform calibrate` writes), got binary "
     "data (.mp4 file)"),
    ([*FLY_FULL, "--camera", "{dir}"], "--camera {dir}: expected a file, got a folder"),
    ([*FLY_FULL, "--camera", "{missing}"], "{missing}: file not found"),
    ([*FLY_FULL, "--motors", "{list}"], "{list}: <top level>: expected a mapping, got list"),
    ([*FLY_HARDWARE, "--camera-device", "{bin}"],
     "{bin}: expected camera device settings (YAML: index, width, height, fps, ...), got "
     "binary data"),
    ([*FLY_HARDWARE, "--camera-device", "{list}"], "{list}: <top level>: expected a mapping"),
    # fly: numbers
    ([*FLY_DIRECT, "--duration", "-1"], "argument --duration: expected seconds > 0"),
    ([*FLY_DIRECT, "--duration", "0"], "argument --duration: expected seconds > 0"),
    ([*FLY_DIRECT, "--duration", "nan"], "argument --duration: expected seconds > 0"),
    ([*FLY_DIRECT, "--duration", "inf"], "argument --duration: expected seconds > 0"),
    ([*FLY_DIRECT, "--rate", "0"], "argument --rate: expected a control rate in Hz from 1"),
    ([*FLY_DIRECT, "--noise-mm", "nan"], "argument --noise-mm: expected a noise in mm"),
    ([*FLY_DIRECT, "--delay-ms", "-5"], "argument --delay-ms: expected a delay in ms"),
    ([*FLY_DIRECT, "--robots", "0"], "argument --robots: expected robots, a whole number from 1"),
    ([*FLY_DIRECT, "--robots", "101"], "argument --robots: expected robots, a whole number"),
    ([*FLY_HARDWARE, "--robots", "7"],
     "--robots 7: on hardware the team is the robots of configs/fleet.yaml (6)"),
    ([*FLY_DIRECT, "--seed", "-1"], "argument --seed: expected a seed, a whole number >= 0"),
    ([*FLY_DIRECT, "--seed", "1.5"], "argument --seed: expected a seed, a whole number >= 0"),
    ([*FLY_DIRECT, "--max-speed", "0"], "argument --max-speed: expected a speed in m/s > 0"),
    ([*FLY_DIRECT, "--max-speed", "-0.1"], "argument --max-speed: expected a speed in m/s > 0"),
    ([*FLY_DIRECT, "--max-speed", "nan"], "argument --max-speed: expected a speed in m/s > 0"),
    ([*FLY_DIRECT, "--max-speed", "35"], "argument --max-speed: expected a speed in m/s > 0 and "
                                         "<= 1, got '35'"),
    # fly: ports, outputs, options that do not go together
    ([*FLY_FULL, "--view", "99999"], "argument --view: expected a TCP port: 1024 to 65535"),
    ([*FLY_FULL, "--view", "-1"], "argument --view: expected a TCP port"),
    ([*FLY_FULL, "--view", "http"], "argument --view: expected a TCP port"),
    ([*FLY_DIRECT, "--view", "8080"], "--view/--video: the annotated camera view needs camera "
                                      "frames: not with --sim direct"),
    ([*FLY_FULL, "--video", "{dir}"], "--video {dir}: expected a file to write, got a folder"),
    ([*FLY_FULL, "--video", "{file}/v.mp4"], "--video {file}/v.mp4: its folder {file}: "
                                             "expected a folder to write into, got a file"),
    ([*FLY_FULL, "--video", "{tmp}/v.txt"], "--video: {tmp}/v.txt: unknown video extension"),
    ([*FLY_DIRECT[:-1], "{file}"], "--out {file}: expected a folder to write into, got a file"),
    ([*FLY_DIRECT[:-1], "{file}/run"], "--out {file}/run: cannot make the folder (Not a "
                                       "directory)"),
    ([*FLY_HARDWARE, "--fast"], "--fast: simulated time needs --dry-run"),
    ([*FLY_DIRECT, "--controller", "lqr"], "argument --controller: invalid choice: 'lqr'"),
    # track
    (["track", "--video", "{missing}"], "{missing}: no such video file or image folder"),
    (["track", "--video", "{file}", "--out", "{tmp}/p.csv"],
     "{file}: cannot read video (not a video, or an unknown codec)"),
    (["track", "--video", "{dir}", "--out", "{tmp}/p.csv"], "{dir}: no images"),
    (["track", "--video", "{dir}", "--camera", "{video}", "--out", "{tmp}/p.csv"],
     "{video}: expected a camera calibration"),
    (["track", "--video", "{dir}", "--fleet", "{list}", "--out", "{tmp}/p.csv"],
     "{list}: <top level>: expected a mapping"),
    (["track", "--video", "{dir}", "--fps", "0"], "argument --fps: expected frames a second > 0"),
    (["track", "--video", "{dir}", "--fps", "nan"], "argument --fps: expected frames a second"),
    (["track", "--video", "{dir}", "--out", "{dir}"],
     "--out {dir}: expected a file to write, got a folder"),
    (["track", "--video", "{dir}", "--out", "{file}/p.csv"],
     "--out {file}/p.csv: its folder {file}: expected a folder to write into, got a file"),
    # record
    ([*RECORD, "--out", "{tmp}/r.mkv", "--seconds", "-1"], "argument --seconds: expected seconds"),
    ([*RECORD, "--out", "{tmp}/r.mkv", "--seconds", "nan"], "argument --seconds: expected"),
    ([*RECORD, "--out", "{tmp}/r.mkv", "--frames", "0"], "argument --frames: expected frames, a "
                                                         "whole number >= 1"),
    ([*RECORD, "--out", "{tmp}/r.mkv", "--fps", "0"], "argument --fps: expected frames a second"),
    (["record", "--camera-index", "-1", "--out", "{tmp}/r.mkv"],
     "argument --camera-index: expected a camera index, a whole number from 0 to 99"),
    (["record", "--camera-index", "99", "--out", "{tmp}/r.mkv", "--frames", "1"],
     "no camera at index 99 (cannot open the device)"),
    (["record", "--camera-index", "100", "--out", "{tmp}/r.mkv"],
     "argument --camera-index: expected a camera index, a whole number from 0 to 99"),
    (["record", "--device-config", "{bin}", "--out", "{tmp}/r.mkv"],
     "{bin}: expected camera device settings"),
    (["record", "--device-config", "{missing}", "--out", "{tmp}/r.mkv"],
     "{missing}: file not found"),
    (["record", "--device-config", "{list}", "--out", "{tmp}/r.mkv"],
     "{list}: <top level>: expected a mapping"),
    ([*RECORD, "--calib", "{video}", "--out", "{tmp}/r.mkv"],
     "{video}: expected a camera calibration"),
    ([*RECORD, "--out", "{dir}"], "--out {dir}: expected a file to write, got a folder"),
    ([*RECORD, "--out", "{file}/r.mkv"], "--out {file}/r.mkv: its folder {file}: expected a "
                                         "folder to write into, got a file"),
    ([*RECORD, "--out", "{tmp}/r.xyz"], "{tmp}/r.xyz: cannot write a MJPG video (expected .mkv "
                                        "for FFV1 or .avi for MJPG"),
    ([*RECORD, "--out", "{tmp}/r.mkv", "--codec", "H264"], "argument --codec: invalid choice"),
    # markers
    (["markers", "--out", "{file}"], "--out {file}: expected a folder to write into, got a file"),
    (["markers", "--out", "{file}/m"], "--out {file}/m: cannot make the folder"),
    (["markers", "--out", "{tmp}/m", "--dpi", "0"], "argument --dpi: expected dots per inch, a "
                                                    "whole number from 72 to 2400, got '0'"),
    (["markers", "--out", "{tmp}/m", "--fleet", "{list}"], "{list}: <top level>: expected a "
                                                           "mapping"),
    (["markers", "--out", "{tmp}/m", "--arena", "{missing}"], "{missing}: file not found"),
    # bricks
    (["bricks", "--timeout", "0"], "argument --timeout: expected seconds > 0 and <= 600"),
    (["bricks", "--timeout", "inf", "--dry-run"], "argument --timeout: expected seconds > 0"),
    (["bricks", "--fleet", "{dir}"], "{dir}: is a folder, expected a YAML file"),
    (["bricks", "--fleet", "{list}"], "{list}: <top level>: expected a mapping"),
    # world
    (["world", "--robots", "0"], "argument --robots: expected robots, a whole number from 1"),
    (["world", "--seed", "-3"], "argument --seed: expected a seed, a whole number >= 0"),
    (["world", "--run-dir", "{file}"], "--run-dir {file}: expected a folder to write into"),
    (["world", "--run-dir", "{tmp}/w", "--camera", "{video}"],
     "{video}: expected a camera calibration"),
    (["world", "--run-dir", "{tmp}/w", "--camera", "{missing}"], "{missing}: file not found"),
    (["world", "--run-dir", "{tmp}/w", "--mission", "{missing}"], "{missing}: file not found"),
    (["world", "--run-dir", "{tmp}/w", "--formation", "blob"], "--formation: expected one of"),
]


@pytest.fixture
def files(tmp_path: Path) -> dict[str, str]:
    """The bad inputs: a folder, binary data, a video file, an empty file, a YAML list, a text
    file, and a path that does not exist."""
    (tmp_path / "folder").mkdir()
    blob = bytes(range(256)) * 16
    (tmp_path / "data.bin").write_bytes(blob)
    (tmp_path / "clip.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + blob)
    (tmp_path / "empty.yaml").write_text("")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    (tmp_path / "note.txt").write_text("not a video\n")
    return {"tmp": str(tmp_path), "run": str(tmp_path / "run"), "dir": str(tmp_path / "folder"),
            "bin": str(tmp_path / "data.bin"), "video": str(tmp_path / "clip.mp4"),
            "empty": str(tmp_path / "empty.yaml"), "list": str(tmp_path / "list.yaml"),
            "file": str(tmp_path / "note.txt"), "missing": str(tmp_path / "none.yaml")}


def run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    code = main(argv)
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize(("argv", "message"), CASES,
                         ids=[" ".join(a[:1] + a[-2:]) for a, _ in CASES])
def test_bad_input_is_one_line_and_exit_2(argv, message, files, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.delenv("NXTFORM_WORLD", raising=False)
    argv = [a.format(**files) for a in argv]
    code, err = run_main(argv, capsys)
    assert code == 2, err
    assert err, "no message"
    last = err[-1]
    assert last.startswith(f"nxtform {argv[0]}: error: "), err
    assert message.format(**files) in last, err
    assert not any("Traceback" in line for line in err)
    # nothing was started or written on the way: no run folder, no world's run folder
    assert not (tmp_path / "run").exists()
    assert not (tmp_path / "w").exists()


def test_view_port_in_use_fails_before_anything_starts(tmp_path, capsys, monkeypatch):
    """Another server on the port: one line naming it and what to do, exit 2, and no world
    launched (its run folder would be there), no telemetry, no run folder at all."""
    monkeypatch.chdir(ROOT)
    monkeypatch.delenv("NXTFORM_WORLD", raising=False)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = tmp_path / "run"
        code, err = run_main(["fly", "--dry-run", "--fast", "--quiet", "--duration", "1",
                              "--out", str(out), "--view", str(port)], capsys)
    assert code == 2
    assert err == [f"nxtform fly: error: --view {port}: 127.0.0.1:{port} is already in use "
                   "(another run's view, or another server): choose another port, or --view 0 "
                   "for any free one"]
    assert not out.exists()


# As a user (not root), binding a port below this fails; run as root, the test drops to
# nobody in a process of its own, having loaded what the command needs first.
AS_USER = """
import os, sys
import nxtform.runtime.run_inputs, nxtform.runtime.whole_loop
from nxtform.cli import build_parser, main
build_parser()  # every command's module
if os.geteuid() == 0:
    os.setgid(65534)
    os.setuid(65534)
sys.exit(main(sys.argv[1:]))
"""


def as_user(argv: list[str]) -> subprocess.CompletedProcess[str]:
    """`nxtform ARGV` as the user nobody (the test runs as root) or as this user."""
    env = {k: v for k, v in os.environ.items() if k != "NXTFORM_WORLD"}
    return subprocess.run([sys.executable, "-c", AS_USER, *argv], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture
def shared_tmp():
    """A folder any user may write to (pytest's own is root's alone when run as root)."""
    path = Path(tempfile.mkdtemp(prefix="nxtform-user-"))
    path.chmod(0o777)
    yield path
    shutil.rmtree(path, ignore_errors=True)


def test_view_on_a_privileged_port_as_a_user(shared_tmp):
    start = Path("/proc/sys/net/ipv4/ip_unprivileged_port_start")
    if start.exists() and int(start.read_text()) <= 80:
        pytest.skip("this machine lets any user bind port 80")
    out = shared_tmp / "run"
    proc = as_user(["fly", "--dry-run", "--fast", "--quiet", "--duration", "1", "--out",
                    str(out), "--view", "80"])
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert err[-1] == ("nxtform fly: error: --view 80: cannot serve the view on 127.0.0.1:80: "
                       "permission denied (a port below 1024 needs root or "
                       "CAP_NET_BIND_SERVICE): choose a port from 1024 to 65535, e.g. "
                       "--view 8080"), proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize(("argv", "message"), [
    (["fly", "--dry-run", "--sim", "direct", "--fast", "--duration", "1", "--out",
      "{locked}/run"], "--out {locked}/run: cannot make the folder (Permission denied)"),
    (["fly", "--dry-run", "--sim", "direct", "--fast", "--duration", "1", "--out",
      "{locked}/sub/run"], "--out {locked}/sub/run: cannot make the folder (Permission denied)"),
    (["markers", "--out", "{locked}"], "--out {locked}: the folder is not writable"),
    (["track", "--video", "{locked}", "--out", "{locked}/p.csv"],
     "--out {locked}/p.csv: its folder {locked}: the folder is not writable"),
    (["world", "--run-dir", "{locked}/w"], "--run-dir {locked}/w: cannot make the folder"),
])
def test_an_output_folder_that_cannot_be_written(argv, message, shared_tmp):
    locked = shared_tmp / "locked"
    locked.mkdir()
    locked.chmod(0o555)  # a user (nobody when the test runs as root) may not write here
    if os.geteuid() != 0 and os.access(locked, os.W_OK):
        pytest.skip("this user may write anywhere")
    proc = as_user([a.format(locked=locked) for a in argv])
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert err[-1].startswith(f"nxtform {argv[0]}: error: "), proc.stderr
    assert message.format(locked=locked) in err[-1], proc.stderr
    assert "Traceback" not in proc.stderr
    assert os.listdir(locked) == []
