"""sd_notify against real AF_UNIX datagram sockets (bridge.notify)."""

from __future__ import annotations

import itertools
import os
import signal
import socket
import statistics
import struct
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from bridge.errors import LinkError
from bridge.notify import Notifier, watchdog_interval_s

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def listener(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A bound datagram socket standing in for systemd, with sender credentials on."""
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
    sock.settimeout(5.0)
    yield sock, str(path)
    sock.close()


def _recv(sock: socket.socket) -> tuple[str, int]:
    """One datagram and the pid of the process that sent it (SCM_CREDENTIALS)."""
    data, ancdata, _, _ = sock.recvmsg(4096, socket.CMSG_SPACE(struct.calcsize("3i")))
    pid = -1
    for level, kind, payload in ancdata:
        if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
            pid, _, _ = struct.unpack("3i", payload[: struct.calcsize("3i")])
    return data.decode(), pid


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "-5"}, None),
        ({"WATCHDOG_USEC": "2s"}, None),
        ({"WATCHDOG_USEC": "2000000"}, 1.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1234"}, 1.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "99"}, None),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "x"}, None),
    ],
)
def test_watchdog_interval_is_half_the_timeout(env: dict[str, str], expected: float | None) -> None:
    assert watchdog_interval_s(env, 1234) == expected


def test_without_a_socket_everything_is_a_no_op() -> None:
    n = Notifier.from_env({"WATCHDOG_USEC": "1000000"})
    assert not n.enabled
    assert n.watchdog_interval_s == 0.5
    assert n.ready() is False
    assert n.status("x") is False
    assert n.pet(0.0) is False
    assert n.stopping() is False


def test_messages_arrive_on_a_path_socket(listener: tuple[socket.socket, str]) -> None:
    sock, path = listener
    n = Notifier.from_env({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("servoing\nrov1") is True
    assert _recv(sock) == ("READY=1\nSTATUS=servoing rov1", os.getpid())
    n.status("holding  at goal")
    assert _recv(sock)[0] == "STATUS=holding at goal"
    n.watchdog()
    assert _recv(sock)[0] == "WATCHDOG=1"
    n.stopping()
    assert _recv(sock)[0] == "STOPPING=1"
    n.close()


def test_messages_arrive_on_an_abstract_socket() -> None:
    name = f"auv-servo-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(5.0)
    try:
        n = Notifier(f"@{name}")
        n.ready()
        assert sock.recv(4096) == b"READY=1"
        n.close()
    finally:
        sock.close()


def test_pet_sends_at_most_once_per_interval(listener: tuple[socket.socket, str]) -> None:
    sock, path = listener
    n = Notifier(path, watchdog_interval=0.5)
    sent = [t for t in (0.0, 0.3, 0.49, 0.5, 0.9, 1.0, 1.2, 2.5) if n.pet(t)]
    assert sent == [0.0, 0.5, 1.0, 2.5]
    sock.settimeout(0.2)
    assert [_recv(sock)[0] for _ in sent] == ["WATCHDOG=1"] * 4
    with pytest.raises(TimeoutError):
        sock.recv(4096)


def test_bad_addresses_raise_naming_the_socket(tmp_path: Path) -> None:
    with pytest.raises(LinkError, match="absolute path"):
        Notifier("relative/notify.sock")
    missing = tmp_path / "nobody.sock"
    with pytest.raises(LinkError, match=str(missing)):
        Notifier(str(missing)).ready()


CHILD = """
import signal, sys, time
from bridge.notify import Notifier

n = Notifier.from_env()
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
n.ready("up")
print("ready", n.watchdog_interval_s, flush=True)
while not stop:
    n.pet(time.monotonic())
    time.sleep(0.005)
n.stopping()
sys.exit(0)
"""


def test_a_service_process_sends_ready_watchdog_at_the_interval_and_stopping_on_sigterm(
    listener: tuple[socket.socket, str],
) -> None:
    sock, path = listener
    usec = 400_000
    env = dict(os.environ, NOTIFY_SOCKET=path, WATCHDOG_USEC=str(usec))
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD], cwd=REPO, env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        first, pid = _recv(sock)
        assert (first, pid) == ("READY=1\nSTATUS=up", proc.pid)
        assert proc.stdout is not None
        assert proc.stdout.readline().split() == ["ready", str(usec / 2e6)]
        stamps: list[float] = []
        while len(stamps) < 6:
            msg, pid = _recv(sock)
            assert (msg, pid) == ("WATCHDOG=1", proc.pid)
            stamps.append(time.monotonic())
        proc.send_signal(signal.SIGTERM)
        while True:
            msg, pid = _recv(sock)
            assert pid == proc.pid
            if msg != "WATCHDOG=1":
                break
        assert msg == "STOPPING=1"
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    interval = usec / 2e6
    # Never early (the rate limit), and each one well inside the timeout systemd enforces.
    assert min(gaps) >= interval - 0.02, gaps
    assert max(gaps) < usec / 1e6, gaps
    assert abs(statistics.median(gaps) - interval) < 0.03, gaps
