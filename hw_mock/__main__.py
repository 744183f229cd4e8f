"""`python -m hw_mock --scenario FILE`: the simulated world on its own, until SIGINT or SIGTERM.

The scenario file (`nxtform.scenario.wire`, written by `nxtform world` or by `nxtform fly
--dry-run`) says which robots, the arena, where they start and the seed; the options here are
the world's devices and clock. The world writes `<run dir>/world.json` (removed when it ends):
everything a controller needs to find its bricks, camera and control socket.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import cv2

from hw_mock.process import WorldOptions, WorldProcess
from hw_mock.wiring import MISTAKES, parse_wiring
from nxtform.errors import ConfigError
from nxtform.scenario.wire import ENV_CLOCK_START, WORLD_FILE, read_scenario
from nxtform.scenario.world_file_cameras import read_cameras_file
from nxtform.timebase import parse_s_ns

# The world's clock starts at this time (seconds, exact decimal) instead of the machine's
# monotonic clock: for tests of a machine that has been up for months. `--clock-start-s` too.


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m hw_mock",
        description="Run the simulated world (robots, mock bricks on ptys, camera) until "
                    "Ctrl-C or SIGTERM. `nxtform world` writes the scenario and starts it.")
    p.add_argument("--scenario", type=Path, required=True,
                   help="scenario.json: the robots, the arena, their start poses, the seed")
    p.add_argument("--camera", type=Path, default=Path("calibration/camera.yaml"))
    p.add_argument("--cameras", type=Path, default=None, metavar="FILE",
                   help="a floor seen by several cameras: FILE lists each camera's name and "
                        "calibration ({'version': 1, 'cameras': [{'name', 'calibration'}, "
                        "...]}, as a run folder's cameras.json; default: the run folder's "
                        "cameras.json if there is one, else the one camera of --camera)")
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--exposure-ms", type=float, default=2.0,
                   help="short, as for tracking: less blur (docs/vision.md) and less latency")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="where world.json goes (default runs/world-<time>)")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="end --linger-s seconds after this process is gone")
    p.add_argument("--linger-s", type=float, default=10.0)
    p.add_argument("--host-delay-ms", type=float, default=6.0,
                   help="lockstep: the controller's computing time per tick, as measured on the "
                        "real-time loop (tracker and control, about 6 ms here)")
    p.add_argument("--clock-start-s", default=os.environ.get(ENV_CLOCK_START),
                   help="start the world's clock at this time (seconds) instead of the "
                        f"machine's monotonic clock, to test long uptimes (or ${ENV_CLOCK_START})")
    p.add_argument("--held", action="store_true",
                   help="start with the clock held: nothing moves until a controller takes it "
                        "in lockstep (nxtform fly --fast), so a run is the same every time")
    p.add_argument("--wiring", default="",
                   help="wiring mistakes built into robots, for the first-flight check: "
                        "ROBOT=MISTAKE[+MISTAKE],... with MISTAKE one of " + ", ".join(MISTAKES)
                        + " (e.g. r2=swapped,r3=left-reversed,r4=marker-rot-90,r5=off)")
    return p


def _clock_start_ns(parser: argparse.ArgumentParser, text: str | None) -> int | None:
    if text is None:
        return None
    try:
        t = parse_s_ns(text)
    except ValueError as exc:
        parser.error(f"--clock-start-s / {ENV_CLOCK_START}: {exc}")
    if t < 0:
        parser.error(f"--clock-start-s / {ENV_CLOCK_START}: expected a time >= 0 s, got "
                     f"{text!r}")
    return t


def main(argv: Sequence[str] | None = None) -> int:
    # A crash in native code (OpenCV, numpy) leaves its Python stacks in the log, and a world
    # that hangs writes them on SIGUSR1: whoever started it can say why it did not come up.
    faulthandler.enable()
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    parser = build_parser()
    a = parser.parse_args(argv)
    clock_start_ns = _clock_start_ns(parser, a.clock_start_s)
    if not a.fps > 0 or not a.exposure_ms > 0:
        parser.error(f"--fps and --exposure-ms: expected values > 0, got {a.fps}, "
                     f"{a.exposure_ms}")
    try:
        scenario = read_scenario(a.scenario)
        cameras = read_cameras_file(a.cameras) if a.cameras is not None else ()
    except ConfigError as exc:
        print(f"python -m hw_mock: error: {exc}", file=sys.stderr)
        return 2
    try:
        wiring = parse_wiring(a.wiring, scenario.fleet.names())
    except ValueError as exc:
        parser.error(f"--wiring: {exc}")
    cv2.setNumThreads(1)  # the machine's other core is the controller's (see whole_loop)
    run_dir = a.run_dir or Path("runs") / time.strftime("world-%Y%m%d-%H%M%S")
    run_dir.mkdir(parents=True, exist_ok=True)
    o = WorldOptions(scenario, a.camera, a.fps, a.exposure_ms / 1000, run_dir, a.parent_pid,
                     a.linger_s, a.host_delay_ms / 1000, clock_start_ns, a.held, wiring,
                     cameras)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    wp = WorldProcess(o).start()
    wfile = run_dir / WORLD_FILE
    try:
        info = wp.info()
        info.write(wfile)
        for name, path in info.bricks.items():
            print(f"brick mock:{name}: {path}")
        print(f"camera: shared memory {info.shm} ({info.image_size[0]}x{info.image_size[1]} "
              f"at {info.fps:g} fps)\ncontrol: {info.control}\nworld: {wfile.resolve()}\n"
              f"fly it: NXTFORM_WORLD={wfile.resolve()} nxtform fly --dry-run [--fast]",
              flush=True)
        _wait_for_the_end(stop, o)
    finally:
        with contextlib.suppress(FileNotFoundError):
            wfile.unlink()
        wp.close()
    return 0


def _wait_for_the_end(stop: threading.Event, o: WorldOptions) -> None:
    """Until SIGINT/SIGTERM, or `linger_s` after the parent (a controller) is gone."""
    orphan_since: float | None = None
    while not stop.wait(0.2):
        if o.parent_pid is not None and os.getppid() != o.parent_pid:
            orphan_since = orphan_since or time.monotonic()
            if time.monotonic() - orphan_since > o.linger_s:
                print("parent gone: world ends", flush=True)
                return


if __name__ == "__main__":
    sys.exit(main())
