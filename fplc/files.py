"""Writing files so that a crash, a kill or a full disk never leaves a half-written one.

Every file fplc writes (formatted specs, generated modules, checkpoints, metrics snapshots, plots, exports) goes
through `atomic_write`: the bytes go to a temporary file in the destination's folder, are flushed and fsynced,
and the temporary file is renamed over the destination (`os.replace`, atomic on POSIX and Windows). Either the old
file or the complete new one is there afterwards, never a truncated mix; a failed write removes its temporary file
and raises the original `OSError` (ENOSPC, EFBIG, EACCES, ...) for the caller to report.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable, Iterator


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: int | None = None) -> Iterator[BinaryIO]:
    """A binary file object whose content replaces `path` atomically when the block ends without an error.

    The new file keeps the permission bits of the file it replaces (or `mode`, or 0o644 less the umask for a
    new one), so `fmt` on a spec does not change who may read it.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        if mode is None:
            try:
                mode = path.stat().st_mode & 0o7777
            except FileNotFoundError:
                umask = os.umask(0)
                os.umask(umask)
                mode = 0o644 & ~umask
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_folder(folder)


def atomic_write(path: str | os.PathLike, data: bytes | str, mode: int | None = None) -> None:
    """Replace `path` with `data` (str is written as UTF-8) atomically and durably."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    with atomic_open(path, mode) as handle:
        handle.write(data)


def atomic_save(path: str | os.PathLike, write: Callable[[BinaryIO], None], mode: int | None = None) -> None:
    """Like `atomic_write` for writers that take a file object (`torch.save`, `savefig`, ...)."""
    with atomic_open(path, mode) as handle:
        write(handle)


def _fsync_folder(folder: Path) -> None:
    """Make the rename itself durable (POSIX); a no-op where folders cannot be opened (Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class LockHeld(Exception):
    """Another process holds the lock at `path`; `holder` is what it wrote there (its pid, or a description)."""

    def __init__(self, path: Path, holder: str):
        super().__init__(f"{path} is held by {holder}")
        self.path, self.holder = path, holder


class ProcessLock:
    """An exclusive `flock` on `path` while this process holds it: a second holder gets `LockHeld` at once
    instead of waiting. The kernel releases it when the process ends however it ends, so a kill leaves no stale
    lock; the file records `note` (who holds it) for the other process's message. POSIX only (fcntl)."""

    def __init__(self, path: str | os.PathLike, note: str):
        import fcntl

        self.path = Path(path)
        self.fd: int | None = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(self.fd, 200).decode("utf-8", "replace").strip() or "another process"
            os.close(self.fd)
            self.fd = None
            raise LockHeld(self.path, holder) from None
        os.ftruncate(self.fd, 0)
        os.write(self.fd, f"{note}\n".encode())

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor releases the flock
            self.fd = None
