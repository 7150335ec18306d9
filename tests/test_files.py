"""Atomic writes: a reader sees the old file or the new one, never half of one."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import robokin.io.files
from robokin.errors import RobokinError
from robokin.io.files import atomic_write, atomic_write_all


def test_writes_text_and_bytes_and_makes_folders(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b" / "out.txt"
    atomic_write(target, "héllo\n")
    assert target.read_bytes() == "héllo\n".encode()
    atomic_write(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    assert os.listdir(target.parent) == ["out.txt"]
    assert target.stat().st_mode & 0o777 == 0o644


def test_a_failed_write_leaves_the_old_file_and_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")

    def broken_replace(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(robokin.io.files.os, "replace", broken_replace)
    with pytest.raises(RobokinError, match="cannot write: No space left on device") as info:
        atomic_write(target, "new")
    assert info.value.file == str(target)
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_an_interrupted_write_cleans_up_and_propagates(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "out.txt"

    def interrupted(src: str, dst: str) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(robokin.io.files.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, "new")
    assert os.listdir(tmp_path) == []


def test_unwritable_targets_are_robokin_errors(tmp_path: Path) -> None:
    (tmp_path / "folder").mkdir()
    with pytest.raises(RobokinError, match="cannot write"):
        atomic_write(tmp_path / "folder", "x")  # a folder is in the way
    (tmp_path / "file").write_text("keep")
    with pytest.raises(RobokinError, match="cannot create folder") as info:
        atomic_write(tmp_path / "file" / "sub" / "out.txt", "x")
    assert info.value.file == str(tmp_path / "file" / "sub")
    assert f"{tmp_path / 'file'} is a file, not a folder" in info.value.message
    assert sorted(os.listdir(tmp_path)) == ["file", "folder"]
    assert os.listdir(tmp_path / "folder") == []
    assert (tmp_path / "file").read_text() == "keep"


def test_a_set_of_files_is_written_whole_or_not_at_all(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    atomic_write_all([(out / "a.txt", "a"), (out / "b.bin", b"b")])
    assert sorted(os.listdir(out)) == ["a.txt", "b.bin"]
    blocked = tmp_path / "blocked"
    (blocked / "c.txt").mkdir(parents=True)  # a folder where the last file goes
    with pytest.raises(RobokinError, match="is a folder"):
        atomic_write_all([(blocked / "a.txt", "new"), (blocked / "c.txt", "c")])
    assert os.listdir(blocked) == ["c.txt"]  # no a.txt, no temporary
    # a write that fails half-way leaves nothing, not even the folder made for the files
    calls = []

    def chmod_fails_the_second_time(path: str, mode: int) -> None:
        calls.append(path)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(robokin.io.files.os, "chmod", chmod_fails_the_second_time)
    fresh = tmp_path / "fresh"
    with pytest.raises(RobokinError, match="No space left"):
        atomic_write_all([(fresh / "a.txt", "a"), (fresh / "b.txt", "b")])
    assert not fresh.exists()
    assert sorted(os.listdir(out)) == ["a.txt", "b.bin"]
