"""Atomic file writes: a crash leaves the previous file or nothing, never half a file.

A process killed with SIGKILL cannot remove its temporary file (`.NAME.tmp-PID` next to NAME); the next
atomic write of NAME deletes such leftovers of processes that no longer run.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path

from ..cancel import check_cancelled


def temporary_path(path) -> Path:
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def remove_stale_temporaries(path) -> list[Path]:
    """Delete `.NAME.tmp-PID` files next to `path` whose process is gone; returns what was removed."""
    path = Path(path)
    prefix = f".{path.name}.tmp-"
    removed = []
    if not path.parent.is_dir():
        return removed
    for p in path.parent.glob(prefix + "*"):
        pid = p.name[len(prefix):]
        if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(p)
    return removed


def _fsync(path: Path) -> None:
    """fsync a file or a directory (where the platform allows it)."""
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_output(path, durable: bool = False, commit_when_cancelled: bool = False):
    """Yield a temporary path next to `path`; rename it over `path` only when the block succeeds.

    durable: fsync the file before and its directory after the rename (survives a power cut, not only a kill).
    commit_when_cancelled: commit even after a stop request (sam.cancel) — for incremental files whose every
    commit holds only finished work (hloc.H5Committer); whole outputs of a stopped job are never committed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    tmp = temporary_path(path)
    try:
        yield tmp
        if not commit_when_cancelled:
            check_cancelled()
        if durable:
            _fsync(tmp)
        os.replace(tmp, path)
        if durable:
            _fsync(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes_atomic(path, data: bytes) -> None:
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def write_text_atomic(path, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))
