"""Atomic outputs: the target appears whole or stays as it was; nothing is left behind."""

from __future__ import annotations

from pathlib import Path

import pytest

from replay.atomic import atomic_output
from replay.errors import OutputError


def test_file_appears_only_on_success(tmp_path: Path) -> None:
    target = tmp_path / "out.jsonl"
    with atomic_output(target) as tmp:
        assert tmp.parent.parent == tmp_path
        assert not tmp.exists()
        tmp.write_text("done\n")
        assert not target.exists()  # nothing at the final path while writing
    assert target.read_text() == "done\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.jsonl"]


def test_error_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "golden.jsonl"
    target.write_text("old\n")
    with pytest.raises(ValueError, match="boom"), atomic_output(target) as tmp:
        tmp.write_text("half")
        raise ValueError("boom")
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["golden.jsonl"]


def test_writer_that_produced_nothing(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match="produced nothing"), atomic_output(tmp_path / "x"):
        pass
    assert list(tmp_path.iterdir()) == []


def test_directories(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    for content in ("first", "second"):
        with atomic_output(bag, directory=True) as tmp:
            tmp.mkdir()
            (tmp / "metadata.yaml").write_text(content)
        assert (bag / "metadata.yaml").read_text() == content
    assert [p.name for p in tmp_path.iterdir()] == ["bag"]


def test_refuses_to_replace_what_is_not_its_kind(tmp_path: Path) -> None:
    precious = tmp_path / "photos"
    precious.mkdir()
    (precious / "a.jpg").write_bytes(b"x")
    with (
        pytest.raises(OutputError, match="exists and is not a rosbag2 bag"),
        atomic_output(precious, directory=True),
    ):
        pytest.fail("must not get here")
    with (
        pytest.raises(OutputError, match="is a directory, expected a file"),
        atomic_output(precious),
    ):
        pytest.fail("must not get here")
    (tmp_path / "f.bag").write_text("x")
    with (
        pytest.raises(OutputError, match="exists and is a file"),
        atomic_output(tmp_path / "f.bag", directory=True),
    ):
        pytest.fail("must not get here")
    assert (precious / "a.jpg").read_bytes() == b"x"


def test_missing_folder(tmp_path: Path) -> None:
    with (
        pytest.raises(OutputError, match=r"folder .*nowhere does not exist"),
        atomic_output(tmp_path / "nowhere" / "g.jsonl"),
    ):
        pytest.fail("must not get here")
