"""systemd's notify protocol (``sd_notify``) over ``$NOTIFY_SOCKET``, with no dependency.

A ``Type=notify`` unit learns that the service is up from ``READY=1``, that its loop still runs
from ``WATCHDOG=1`` (at least every ``WatchdogSec``; systemd passes that as ``$WATCHDOG_USEC``),
and that it is going down from ``STOPPING=1``. ``STATUS=`` is the line ``systemctl status``
shows. Each message is one datagram on an ``AF_UNIX`` socket; a socket name starting with ``@``
is in the abstract namespace. Outside systemd (no ``$NOTIFY_SOCKET``) every call is a no-op, so
the service runs the same from a shell.

Usage in a service loop::

    notifier = Notifier.from_env()
    notifier.ready("servoing rov1")
    while running:
        step()
        notifier.pet(time.monotonic())   # sends WATCHDOG=1 once per watchdog_interval_s
    notifier.stopping()
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping

from bridge.errors import LinkError

__all__ = ["Notifier", "watchdog_interval_s"]


def watchdog_interval_s(env: Mapping[str, str], pid: int) -> float | None:
    """How often to send ``WATCHDOG=1``: half of ``$WATCHDOG_USEC``, in seconds.

    ``None`` when no watchdog is asked for: ``$WATCHDOG_USEC`` unset, not a positive integer,
    or ``$WATCHDOG_PID`` set to another process (the variables were inherited by a child).
    Half the timeout is what ``sd_watchdog_enabled(3)`` recommends: one late kick does not
    kill the service.
    """
    usec = env.get("WATCHDOG_USEC", "")
    if not usec.isdigit() or int(usec) <= 0:
        return None
    owner = env.get("WATCHDOG_PID", "")
    if owner and (not owner.isdigit() or int(owner) != pid):
        return None
    return int(usec) / 2e6


class Notifier:
    """Sends notify messages to systemd; every method is a no-op without a socket.

    Args:
        address: the value of ``$NOTIFY_SOCKET`` (a path, or ``@name`` for the abstract
            namespace); empty for none.
        watchdog_interval: seconds between ``WATCHDOG=1`` messages, ``None`` for no watchdog.
    """

    def __init__(self, address: str = "", *, watchdog_interval: float | None = None) -> None:
        if address and address[0] not in "/@":
            raise LinkError(f"NOTIFY_SOCKET={address!r}: must be an absolute path or @name")
        self._address = "\0" + address[1:] if address.startswith("@") else address
        self._display = address
        self._sock: socket.socket | None = None
        self.watchdog_interval_s = watchdog_interval
        self._last_pet: float | None = None

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> Notifier:
        """A notifier from ``$NOTIFY_SOCKET``, ``$WATCHDOG_USEC`` and ``$WATCHDOG_PID``."""
        env = os.environ if env is None else env
        return cls(
            env.get("NOTIFY_SOCKET", ""),
            watchdog_interval=watchdog_interval_s(env, os.getpid()),
        )

    @property
    def enabled(self) -> bool:
        """Whether there is a socket to talk to."""
        return bool(self._address)

    def notify(self, message: str) -> bool:
        """Send one raw message (``KEY=value`` lines); returns whether it was sent.

        Raises:
            LinkError: when the socket exists but cannot be written (systemd went away or
                the path is wrong), naming the socket.
        """
        if not self._address:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(message.encode(), self._address)
        except OSError as err:
            raise LinkError(
                f"NOTIFY_SOCKET={self._display}: cannot send {message!r}: {err}"
            ) from err
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (with a ``STATUS=`` line when given): start-up is complete."""
        return self.notify("READY=1" if status is None else f"READY=1\nSTATUS={_line(status)}")

    def status(self, text: str) -> bool:
        """``STATUS=text``: the one-line state ``systemctl status`` shows."""
        return self.notify(f"STATUS={_line(text)}")

    def watchdog(self) -> bool:
        """``WATCHDOG=1`` now (see :meth:`pet` for the rate-limited form)."""
        return self.notify("WATCHDOG=1")

    def pet(self, now: float) -> bool:
        """Send ``WATCHDOG=1`` when ``watchdog_interval_s`` has passed since the last one.

        Call it once per loop iteration with a monotonic clock; it sends at most one datagram
        per interval, and only when a watchdog was asked for. Returns whether it sent.
        """
        if self.watchdog_interval_s is None or not self._address:
            return False
        if self._last_pet is not None and now - self._last_pet < self.watchdog_interval_s:
            return False
        self._last_pet = now
        return self.watchdog()

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1``: the service is shutting down on purpose."""
        return self.notify(
            "STOPPING=1" if status is None else f"STOPPING=1\nSTATUS={_line(status)}"
        )

    def close(self) -> None:
        """Close the socket (a later message opens it again)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _line(text: str) -> str:
    """A status must stay one line: a newline would start a new ``KEY=`` assignment."""
    return " ".join(text.split())
