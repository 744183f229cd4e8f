"""`nxtform bricks`: the table against mock bricks, and bad input as one line + exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from nxtform.cli import main
from nxtform.config import load_fleet

FLEET = Path(__file__).resolve().parents[2] / "configs" / "fleet.yaml"


def test_dry_run_lists_every_brick_up_with_battery_and_round_trip(capsys):
    assert main(["bricks", "--fleet", str(FLEET), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in out if line[:1] == "r" and not line.startswith("robot")]
    fleet = load_fleet(FLEET)
    assert [r[0] for r in rows] == fleet.names()
    for r in rows:
        assert r[2] == "up" and r[3] == "7800" and r[5] == "yes"
        assert float(r[4]) >= 1000 / 13 - 1  # the mock's Bluetooth round trip, never less
    assert out[-1] == f"{len(fleet.robots)} of {len(fleet.robots)} up"


def test_mock_bricks_without_dry_run_is_bad_input(tmp_path, capsys):
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(
        "robots:\n"
        "  - {name: m1, marker_id: 1, marker_size_m: 0.08, marker_height_m: 0.12,\n"
        "     brick: 'mock:m1', wheel_radius_m: 0.028, track_m: 0.12}\n"
    )
    assert main(["bricks", "--fleet", str(fleet)]) == 2
    err = capsys.readouterr().err
    assert "robot m1" in err and "--dry-run" in err and len(err.strip().splitlines()) == 1


def test_missing_fleet_file_and_bad_timeout(tmp_path, capsys):
    assert main(["bricks", "--fleet", str(tmp_path / "none.yaml"), "--dry-run"]) == 2
    assert "none.yaml: file not found" in capsys.readouterr().err
    assert main(["bricks", "--fleet", str(FLEET), "--timeout", "0"]) == 2
    assert "--timeout" in capsys.readouterr().err


def test_unreachable_device_is_shown_down(tmp_path, capsys):
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(
        "robots:\n"
        f"  - {{name: far, marker_id: 1, marker_size_m: 0.08, marker_height_m: 0.12,\n"
        f"     brick: '{tmp_path / 'rfcomm9'}', wheel_radius_m: 0.028, track_m: 0.12}}\n"
    )
    assert main(["bricks", "--fleet", str(fleet), "--timeout", "0.6"]) == 1
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("far"))
    assert " down " in row and "BrickNotFoundError" not in row
    assert f"no device file {tmp_path / 'rfcomm9'} (ENOENT): " in row and "rfcomm bind" in row
    assert out.splitlines()[-1] == "0 of 1 up"


@pytest.mark.parametrize("bad", ["--timeout=-1", "--timeout=nan"])
def test_timeout_must_be_positive(bad, capsys):
    assert main(["bricks", "--fleet", str(FLEET), bad]) == 2


def test_unreachable_bricks_show_the_cause_and_the_fix_in_one_line(tmp_path, capsys, monkeypatch):
    """No Bluetooth in this Python (and no PyBluez), no libusb: each row says so, not
    BrickNotFoundError / NoBackendError."""
    import socket
    import sys

    import usb.core

    def no_libusb(*args, **kwargs):
        raise usb.core.NoBackendError("No backend available")

    monkeypatch.delattr(socket, "AF_BLUETOOTH", raising=False)
    monkeypatch.setitem(sys.modules, "bluetooth", None)
    monkeypatch.setitem(sys.modules, "libusb_package", None)
    monkeypatch.setattr(usb.core, "find", no_libusb)
    fleet = tmp_path / "fleet.yaml"
    fleet.write_text(
        "robots:\n"
        "  - {name: bt, marker_id: 1, marker_size_m: 0.08, marker_height_m: 0.12,\n"
        "     brick: '00:16:53:01:02:03', wheel_radius_m: 0.028, track_m: 0.12}\n"
        "  - {name: cable, marker_id: 2, marker_size_m: 0.08, marker_height_m: 0.12,\n"
        "     brick: usb, wheel_radius_m: 0.028, track_m: 0.12}\n"
    )
    assert main(["bricks", "--fleet", str(fleet), "--timeout", "0.6"]) == 1
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith(("bt", "cab"))}
    assert " down " in rows["bt"] and " down " in rows["cable"]
    assert "  this Python has no Bluetooth sockets (socket.AF_BLUETOOTH" in rows["bt"]
    assert "sudo rfcomm bind 0 00:16:53:01:02:03" in rows["bt"]
    assert "  libusb is not installed (pyusb: no backend available): pip install" in rows["cable"]
    assert "Error" not in out  # no exception names
    assert out.splitlines()[-1] == "0 of 2 up"
