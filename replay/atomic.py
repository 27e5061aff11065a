"""Atomic outputs: a file or bag directory appears whole at its final path, or not at all.

Writers write into a hidden temporary folder next to the target (same file system, so the final
``os.replace`` is a rename) and the result is moved into place only when the writer finished
without an error. A failure leaves the target as it was: no golden file or bag half-written.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from replay.errors import OutputError

__all__ = ["atomic_output"]


@contextmanager
def atomic_output(target: str | os.PathLike[str], *, directory: bool = False) -> Iterator[Path]:
    """Yield a path that does not exist yet; on success move it to ``target`` in one rename.

    The yielded path lies in a fresh hidden folder beside ``target``; the caller creates a file
    there (or, with ``directory=True``, a directory such as a rosbag2 bag). On a clean exit it
    replaces ``target``; on an exception the temporary folder is removed and ``target`` is left
    untouched.

    An existing file is replaced. An existing directory is replaced only by a directory, and only
    when it is empty or holds a rosbag2 ``metadata.yaml``, so that a typo in an output path
    cannot delete an unrelated folder.

    Args:
        target: the final path.
        directory: whether the output is a directory (rosbag2) rather than a file.

    Raises:
        OutputError: the parent folder is missing or not writable, or ``target`` is an existing
            path of the wrong kind.
    """
    final = Path(target)
    parent = final.parent if str(final.parent) else Path()
    if not parent.is_dir():
        raise OutputError(f"{final}: cannot write, folder {parent} does not exist")
    _check_replaceable(final, directory=directory)
    try:
        tmpdir = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=parent))
    except OSError as err:
        raise OutputError(f"{final}: cannot write in {parent}: {err.strerror}") from err
    try:
        yield tmpdir / final.name
        produced = tmpdir / final.name
        if not produced.exists():
            raise OutputError(f"{final}: the writer produced nothing")
        _check_replaceable(final, directory=directory)
        _move_into_place(produced, final, tmpdir)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def _check_replaceable(final: Path, *, directory: bool) -> None:
    if not final.exists():
        return
    if final.is_dir():
        if not directory:
            raise OutputError(f"{final}: is a directory, expected a file path")
        if any(final.iterdir()) and not (final / "metadata.yaml").is_file():
            raise OutputError(f"{final}: exists and is not a rosbag2 bag, not overwriting it")
    elif directory:
        raise OutputError(f"{final}: exists and is a file, expected a bag directory")


def _move_into_place(produced: Path, final: Path, tmpdir: Path) -> None:
    try:
        if final.is_dir():
            # os.replace cannot rename over a non-empty directory: move the old one aside first
            # (into the temporary folder, removed afterwards), then rename the new one in.
            old = tmpdir / (final.name + ".old")
            final.replace(old)
            try:
                produced.replace(final)
            except OSError:
                with suppress(OSError):
                    old.replace(final)
                raise
        else:
            produced.replace(final)
    except OSError as err:
        raise OutputError(f"{final}: cannot move the finished output into place: {err}") from err
