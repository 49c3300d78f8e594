"""Atomic writes: permissions follow the umask, a whole folder is replaced at once, bad output paths are refused."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from r2c.atomic import (
    atomic_write_bytes,
    atomic_write_json,
    check_output_folder,
    current_umask,
    replaced_folder,
)
from r2c.errors import R2CError


@contextmanager
def umask(mask: int) -> Iterator[None]:
    previous = os.umask(mask)
    try:
        yield
    finally:
        os.umask(previous)


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize(("mask", "expected"), [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_atomic_files_honour_the_umask(tmp_path: Path, mask: int, expected: int) -> None:
    with umask(mask):
        assert current_umask() == mask
        atomic_write_bytes(tmp_path / "a.bin", b"x")
        atomic_write_json(tmp_path / "b.json", {"k": 1})
        atomic_write_bytes(tmp_path / "a.bin", b"y")  # replacing keeps the umask's mode too
    assert mode(tmp_path / "a.bin") == expected
    assert mode(tmp_path / "b.json") == expected
    assert (tmp_path / "a.bin").read_bytes() == b"y"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "b.json"]  # no temporary file left


def test_replaced_folder_swaps_on_success_and_keeps_the_old_on_failure(tmp_path: Path) -> None:
    out = tmp_path / "results"
    with replaced_folder(out) as staging:
        (staging / "summary.csv").write_text("old")
        (staging / "grids").mkdir()
        (staging / "grids" / "a.png").write_text("old grid")
    assert (out / "summary.csv").read_text() == "old" and (out / "grids" / "a.png").is_file()

    with pytest.raises(RuntimeError), replaced_folder(out) as staging:
        (staging / "grids").mkdir()
        (staging / "grids" / "a.png").write_text("new grid")
        raise RuntimeError("the run fails half-way")
    assert (out / "summary.csv").read_text() == "old" and (out / "grids" / "a.png").read_text() == "old grid"

    with replaced_folder(out) as staging:
        (staging / "views.csv").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["views.csv"]  # nothing of the old folder is mixed in
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]  # no staging folder left


def test_replaced_folder_has_the_umask_mode(tmp_path: Path) -> None:
    with umask(0o022), replaced_folder(tmp_path / "r") as staging:
        (staging / "f").write_text("x")
    assert mode(tmp_path / "r") == 0o755


def test_output_folder_below_a_file_is_refused(tmp_path: Path) -> None:
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    with pytest.raises(R2CError, match=r"plain\.txt is a file, not a folder"):
        check_output_folder(plain / "sub" / "out")
    with pytest.raises(R2CError, match="exists and is not a folder"):
        check_output_folder(plain)
    check_output_folder(tmp_path / "new" / "deeper")  # creatable: fine, and nothing is created
    assert not (tmp_path / "new").exists()


def test_replaced_folder_without_an_atomic_exchange(tmp_path: Path, monkeypatch) -> None:
    # Where renameat2 is missing (other systems, some file systems) two renames do the swap.
    monkeypatch.setattr("r2c.atomic._exchange", lambda a, b: False)
    out = tmp_path / "results"
    out.mkdir()
    (out / "old.csv").write_text("old")
    with replaced_folder(out) as staging:
        (staging / "new.csv").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["new.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]
