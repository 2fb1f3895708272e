"""Atomic file writes: a crash, a full disk or a failed write never leaves half a file.

Each file's bytes go to a new temporary file beside its target (same folder, so
same file system), are flushed and ``fsync``-ed, and only when *every* file of a
call is written are the temporaries ``os.replace``-d over their targets, in the
order given.  A failure before the renames leaves every target as it was and no
temporary behind; only a failing rename itself (rare: the folder vanished) can
leave the earlier targets of a set replaced.

A new file gets the usual ``0o666`` less the umask; a file that is replaced
keeps its permission bits.

Errors are :class:`AtomicWriteError`, an ``OSError`` that also says at which
``stage`` it failed (``"create"``: no temporary file could be made in the
target's folder; ``"write"``: writing, syncing or renaming failed), so a
caller can word its own message; callers that only know ``OSError`` keep
working.
"""
from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Callable, Iterable

__all__ = ["AtomicWriteError", "write_files", "write_bytes", "write_text", "write_via"]


class AtomicWriteError(OSError):
    """An atomic write failed; ``stage`` is ``"create"`` or ``"write"``, ``path`` the target."""

    def __init__(self, stage: str, path: Path, cause: OSError):
        super().__init__(cause.errno, cause.strerror or str(cause), str(path))
        self.stage = stage
        self.path = Path(path)


def _temp_path(path: Path) -> Path:
    return path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"


def _unlink_quietly(tmp: Path) -> None:
    try:
        os.unlink(tmp)
    except OSError:
        pass


def write_files(items: Iterable[tuple[str | os.PathLike, bytes]]) -> None:
    """Write each ``(path, data)``; rename them into place only when all are written."""
    temps: list[tuple[Path, Path]] = []
    stage, target = "create", Path()
    try:
        for path, data in items:
            target = path = Path(path)
            stage = "create"
            try:
                old_mode = path.stat().st_mode & 0o7777
            except FileNotFoundError:
                old_mode = None
            tmp = _temp_path(path)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # umasked
            temps.append((tmp, path))
            stage = "write"
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            if old_mode is not None:
                os.chmod(tmp, old_mode)
        stage = "write"
        while temps:
            tmp, target = temps[0]
            os.replace(tmp, target)
            temps.pop(0)
    except OSError as exc:
        raise AtomicWriteError(stage, target, exc) from exc
    finally:
        for tmp, _ in temps:
            _unlink_quietly(tmp)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    write_files([(path, data)])


def write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """``text`` as written, no newline translation."""
    write_files([(path, text.encode(encoding))])


def write_via(path: str | os.PathLike, writer: Callable) -> Path:
    """Atomically write the bytes ``writer(binary_file)`` produces (a figure's ``savefig``).

    The writer runs first, into memory: if it raises, nothing is written."""
    import io
    buf = io.BytesIO()
    writer(buf)
    write_files([(path, buf.getvalue())])
    return Path(path)
