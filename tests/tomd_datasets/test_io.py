"""Atomic writes give files the mode a plain open() would, not the temporary file's 0600."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from tomd_datasets._io import atomic_write_bytes, atomic_write_text


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_a_new_file_gets_open_s_mode(tmp_path: Path) -> None:
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    atomic_write_text(tmp_path / "atomic.txt", "x")
    assert _mode(tmp_path / "atomic.txt") == _mode(plain)
    assert _mode(plain) & 0o044, "the umask of this test run hides group/other reads"


def test_an_existing_file_keeps_its_mode(tmp_path: Path) -> None:
    p = tmp_path / "card.md"
    p.write_text("old")
    os.chmod(p, 0o640)
    atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"new"
    assert _mode(p) == 0o640
    assert not list(tmp_path.glob(".*.tmp"))
