"""Each way a connect fails gives one line naming the cause and the fix: Bluetooth errors
simulated with a `socket` module whose RFCOMM connect fails as BlueZ's does, device files with
the errors their open gives."""

from __future__ import annotations

import errno
import grp
import os
import socket
import types
from typing import ClassVar

import nxt.locator
import pytest

from nxtform.config import BrickAddress
from nxtform.drive import rfcomm
from nxtform.drive.connect import NoCttyDevFileSock, address_connector, connect_devfile
from nxtform.drive.connect_errors import BrickConnectError, error_code

ADDR = "00:16:53:0A:0B:0C"


class FailingRfcomm:
    """An RFCOMM socket whose connect fails with `fail`; remembers being closed."""

    instances: ClassVar[list[FailingRfcomm]] = []

    def __init__(self, fail: BaseException) -> None:
        self.fail = fail
        self.closed = False
        FailingRfcomm.instances.append(self)

    def settimeout(self, value: float | None) -> None:
        pass

    def connect(self, address: tuple[str, int]) -> None:
        raise self.fail

    def close(self) -> None:
        self.closed = True


def bluez(monkeypatch: pytest.MonkeyPatch, *, connect: BaseException | None = None,
          create: OSError | None = None) -> None:
    """This Python has RFCOMM sockets; creating one raises `create`, connecting `connect`."""
    def make(family: int, kind: int, proto: int) -> FailingRfcomm:
        if create is not None:
            raise create
        assert connect is not None
        return FailingRfcomm(connect)

    FailingRfcomm.instances = []
    monkeypatch.setattr(rfcomm, "socket", types.SimpleNamespace(
        AF_BLUETOOTH=31, BTPROTO_RFCOMM=3, SOCK_STREAM=socket.SOCK_STREAM,
        socket=make))


def os_error(code: int) -> OSError:
    return OSError(code, os.strerror(code))


def one_line(fn) -> BrickConnectError:
    with pytest.raises(BrickConnectError) as info:
        fn()
    assert "\n" not in str(info.value)
    assert isinstance(info.value, nxt.locator.BrickNotFoundError)  # as nxt-python's callers expect
    return info.value


PAIR = f"pair {ADDR} (PIN 1234 on the computer and on the brick), trust {ADDR}"


@pytest.mark.parametrize(("code", "cause", "fix"), [
    (errno.EHOSTDOWN, "brick off or out of range (EHOSTDOWN: it did not answer)", "switch it on"),
    (errno.ETIMEDOUT, "brick off or out of range (ETIMEDOUT", "within a few metres"),
    (errno.EHOSTUNREACH, "no Bluetooth adapter is up (EHOSTUNREACH)", "bluetoothctl power on"),
    (errno.ENODEV, "no Bluetooth adapter is up (ENODEV)", "rfkill unblock bluetooth"),
    (errno.EADDRNOTAVAIL, "no Bluetooth adapter is up (EADDRNOTAVAIL)", "plug one in"),
    (errno.EACCES, "brick not paired with this computer (EACCES: authentication failed)", PAIR),
    (errno.EBADE, "brick not paired with this computer (EBADE", "bluetoothctl, then: power on"),
    (errno.ECONNREFUSED, "the brick refused the connection (ECONNREFUSED): not paired", PAIR),
    (errno.ECONNRESET, "the brick refused the connection (ECONNRESET)", "end the other"),
    (errno.EBUSY, "the Bluetooth adapter is busy (EBUSY", "try again"),
    (errno.EIO, f"Bluetooth connect to {ADDR} failed ([Errno 5]", "docs/hardware.md"),
])
def test_each_bluetooth_connect_errno_is_its_cause_and_fix(monkeypatch, code, cause, fix):
    bluez(monkeypatch, connect=os_error(code))
    err = one_line(address_connector(BrickAddress("bluetooth", ADDR)))
    line = str(err)
    assert line.startswith(cause) and fix in err.fix and line == f"{err.cause}: {err.fix}"
    assert err.errno == code
    assert FailingRfcomm.instances[0].closed


def test_the_connect_deadline_passing_is_brick_off_or_out_of_range(monkeypatch):
    bluez(monkeypatch, connect=TimeoutError("timed out"))  # what a socket timeout raises
    err = one_line(address_connector(BrickAddress("bluetooth", ADDR), timeout_s=2.5))
    assert str(err).startswith("brick off or out of range (no answer within 2.5 s): switch it on")
    assert FailingRfcomm.instances[0].closed


@pytest.mark.parametrize(("code", "cause"), [
    (errno.EAFNOSUPPORT, "this system's kernel has no Bluetooth sockets (EAFNOSUPPORT): load"),
    (errno.EPERM, "not allowed to open a Bluetooth socket (EPERM): a sandbox"),
])
def test_a_socket_the_system_will_not_create(monkeypatch, code, cause):
    bluez(monkeypatch, create=os_error(code))
    assert str(one_line(address_connector(BrickAddress("bluetooth", ADDR)))).startswith(cause)


def test_an_interrupt_during_connect_is_not_turned_into_a_brick_error(monkeypatch):
    bluez(monkeypatch, connect=KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        address_connector(BrickAddress("bluetooth", ADDR))()
    assert FailingRfcomm.instances[0].closed


def test_error_code_reads_every_form_pybluez_has_used():
    assert error_code(OSError(errno.EHOSTDOWN, "Host is down")) == errno.EHOSTDOWN
    assert error_code(Exception("(111, 'Connection refused')")) == 111
    assert error_code(Exception("timed out")) is None


# ------------------------------------------------------------------------ device files

def test_a_missing_device_file_says_bind_it(tmp_path):
    path = str(tmp_path / "rfcomm0")
    line = str(one_line(lambda: connect_devfile(path)))
    assert line.startswith(f"no device file {path} (ENOENT): bind it to the brick (again after")
    assert "sudo rfcomm bind 0 00:16:53:" in line


def fail_open(monkeypatch: pytest.MonkeyPatch, code: int) -> None:
    def connect(self: object) -> None:
        raise os_error(code)
    monkeypatch.setattr(NoCttyDevFileSock, "connect", connect)


def test_permission_denied_on_the_device_file_names_its_group(tmp_path, monkeypatch):
    path = tmp_path / "rfcomm0"
    path.touch()
    group = grp.getgrgid(path.stat().st_gid).gr_name
    fail_open(monkeypatch, errno.EACCES)
    monkeypatch.setattr(os, "access", lambda p, mode: False)  # as a user outside its group
    line = str(one_line(lambda: connect_devfile(str(path))))
    assert line == (f"permission denied on {path} (EACCES; its group is {group}): "
                    f"sudo usermod -aG {group} $USER, then log out and in again")


def test_eacces_on_a_device_file_one_may_open_is_bluetooth_authentication(tmp_path, monkeypatch):
    path = tmp_path / "rfcomm0"
    path.touch()
    fail_open(monkeypatch, errno.EACCES)
    monkeypatch.setattr(os, "access", lambda p, mode: True)
    line = str(one_line(lambda: connect_devfile(str(path))))
    assert line.startswith("brick not paired with this computer (EACCES") and "bluetoothctl" in line


@pytest.mark.parametrize(("code", "cause"), [
    (errno.ENODEV, "is not bound to a brick (ENODEV): sudo rfcomm bind 0"),
    (errno.EHOSTDOWN, "brick off or out of range (EHOSTDOWN"),  # the open makes the connection
    (errno.EHOSTUNREACH, "no Bluetooth adapter is up (EHOSTUNREACH)"),
    (errno.EISDIR, "cannot open"),
])
def test_device_file_open_errors(tmp_path, monkeypatch, code, cause):
    fail_open(monkeypatch, code)
    assert cause in str(one_line(lambda: connect_devfile(str(tmp_path / "rfcomm0"))))


def test_a_file_that_is_not_a_terminal(tmp_path):
    path = tmp_path / "notatty"
    path.write_bytes(b"")
    line = str(one_line(lambda: connect_devfile(str(path))))
    assert line.startswith(f"{path} is not a serial device (") and "/dev/rfcomm0" in line


# A session leader with no terminal (an agent `fly --agents` starts with setsid, a systemd
# service) opens a brick's tty through connect_devfile and reports whether it now has a
# controlling terminal, then whether it outlived the other end's hang-up.
_SESSION_LEADER = """
import os, sys, time
from nxtform.drive.connect import connect_devfile
brick = connect_devfile(sys.argv[1])
try:
    os.close(os.open("/dev/tty", os.O_RDWR))
    print("ctty", flush=True)
except OSError:
    print("no ctty", flush=True)
sys.stdin.readline()  # the other end hangs up meanwhile
time.sleep(0.2)
print("alive", flush=True)
"""


def test_a_brick_tty_never_becomes_the_controlling_terminal(tmp_path):
    """Linux gives a session leader without a terminal the first tty it opens (without
    O_NOCTTY) as its controlling terminal; when that link hangs up (a lost mock brick's pty
    closed, an rfcomm link dropped) the kernel sends it SIGHUP, and it ends: a brick agent
    holding four robots died with the first one lost."""
    import subprocess
    import sys

    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)
    proc = subprocess.Popen([sys.executable, "-c", _SESSION_LEADER, path], text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            start_new_session=True)
    try:
        assert proc.stdout is not None and proc.stdin is not None
        assert proc.stdout.readline().strip() == "no ctty"
        os.close(master)  # the brick's end goes
        master = -1
        proc.stdin.write("\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "alive"
        assert proc.wait(10) == 0
    finally:
        if master >= 0:
            os.close(master)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
