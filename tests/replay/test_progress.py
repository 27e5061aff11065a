"""The progress bar draws on a terminal only, and never when quiet."""

from __future__ import annotations

import io
import os
import select

import pytest

from replay.progress import ProgressBar


def _read_all(fd: int) -> str:
    chunks = []
    while select.select([fd], [], [], 0.2)[0]:
        data = os.read(fd, 4096)
        if not data:
            break
        chunks.append(data)
    return b"".join(chunks).decode()


def test_silent_when_not_a_terminal() -> None:
    stream = io.StringIO()
    with ProgressBar(10, label="replay", stream=stream) as bar:
        for _ in range(10):
            bar.update()
    assert not bar.enabled
    assert bar.count == 10
    assert stream.getvalue() == ""


def test_draws_on_a_terminal_and_is_quiet_on_request() -> None:
    master, slave = os.openpty()
    try:
        with os.fdopen(slave, "w", closefd=False) as tty:
            with ProgressBar(10, label="replay", stream=tty, min_interval_s=0.0, width=10) as bar:
                assert bar.enabled
                for _ in range(5):
                    bar.update()
                assert "replay [#####.....]  50%  5/10" in bar.render()
                bar.update(5)
            drawn = _read_all(master)
            assert "\rreplay [#####.....]  50%  5/10" in drawn
            assert "replay [##########] 100%  10/10" in drawn
            assert drawn.endswith(("\n", "\r\n"))
            with ProgressBar(10, stream=tty, quiet=True) as quiet:
                quiet.update(3)
            assert not quiet.enabled
            assert _read_all(master) == ""
    finally:
        os.close(master)
        os.close(slave)


def test_unknown_total_shows_a_count() -> None:
    bar = ProgressBar(None, label="frames", stream=io.StringIO())
    bar.update(7)
    assert bar.render().startswith("frames 7  ")
    with pytest.raises(ValueError, match="total"):
        ProgressBar(-1)
