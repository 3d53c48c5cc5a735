"""Atomic output: nothing half-written, existing files kept, ordinary permissions."""

from __future__ import annotations

import os
import stat

import pytest

from rgbnwarp._shared.atomic import atomic_path, atomic_write_text


def test_written_file_has_ordinary_permissions(tmp_path):
    target = tmp_path / "out.txt"
    atomic_write_text(target, "hello")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask
    assert target.read_text() == "hello"


def test_failure_leaves_existing_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.png"
    target.write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.png"]


def test_temporary_keeps_the_suffix(tmp_path):
    with atomic_path(tmp_path / "image.png") as tmp:
        assert tmp.suffix == ".png"
        assert tmp.parent == tmp_path
        tmp.write_bytes(b"x")
    assert (tmp_path / "image.png").read_bytes() == b"x"
