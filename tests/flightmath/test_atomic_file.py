"""flightmath.atomic_file: all or nothing, nothing left behind, errors say the stage."""
from __future__ import annotations

import errno
import os

import pytest

from flightmath import atomic_file
from flightmath.atomic_file import AtomicWriteError


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_writes_new_file_with_umasked_mode_and_keeps_an_old_files_mode(tmp_path):
    new = tmp_path / "new.txt"
    atomic_file.write_text(new, "a\nb\n")
    assert new.read_bytes() == b"a\nb\n"
    umask = os.umask(0)
    os.umask(umask)
    assert new.stat().st_mode & 0o777 == 0o666 & ~umask

    old = tmp_path / "old.txt"
    old.write_text("before")
    old.chmod(0o640)
    atomic_file.write_bytes(old, b"after")
    assert old.read_bytes() == b"after" and old.stat().st_mode & 0o777 == 0o640
    assert _names(tmp_path) == ["new.txt", "old.txt"]


def test_a_set_is_renamed_only_when_every_file_is_written(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "missing" / "b.bin"
    a.write_bytes(b"old a")
    with pytest.raises(AtomicWriteError) as err:
        atomic_file.write_files([(a, b"new a"), (b, b"new b")])
    assert err.value.stage == "create" and err.value.path == b
    assert err.value.errno == errno.ENOENT and isinstance(err.value, OSError)
    assert a.read_bytes() == b"old a"                 # not renamed: b failed first
    assert _names(tmp_path) == ["a.bin"]              # a's temporary is gone


def test_a_failed_write_leaves_the_target_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "t.toml"
    target.write_text("precious")

    def full_disk(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(atomic_file.os, "fsync", full_disk)
    with pytest.raises(AtomicWriteError) as err:
        atomic_file.write_text(target, "new")
    assert err.value.stage == "write" and err.value.strerror == os.strerror(errno.ENOSPC)
    assert target.read_text() == "precious" and _names(tmp_path) == ["t.toml"]


def test_an_interrupt_mid_write_is_re_raised_and_cleans_up(tmp_path, monkeypatch):
    def interrupted(fd):
        raise KeyboardInterrupt
    monkeypatch.setattr(atomic_file.os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        atomic_file.write_files([(tmp_path / "x", b"1"), (tmp_path / "y", b"2")])
    assert _names(tmp_path) == []


def test_write_via_writes_nothing_when_the_writer_fails(tmp_path):
    def broken(f):
        f.write(b"half")
        raise ValueError("encoder failed")
    with pytest.raises(ValueError, match="encoder failed"):
        atomic_file.write_via(tmp_path / "fig.png", broken)
    assert _names(tmp_path) == []
    assert atomic_file.write_via(tmp_path / "fig.png", lambda f: f.write(b"png")).read_bytes() == b"png"
