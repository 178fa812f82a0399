"""Output paths: checked before the work starts, and held by one writer at a time.

``check_writable`` fails at once, with one clear message, where a command would otherwise
do all its work and then die writing the result. ``hold`` takes an OS lock (``fcntl.flock``
on a lock file beside the output) that the kernel releases when the holding process dies, so
a killed run never leaves a stale lock; a second writer is refused, told which process holds
the output.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from swarm_mj.errors import UserError


def check_writable(path: str | Path, *, what: str = "output", folder: bool = False) -> Path:
    """Refuse at once an output that cannot be written: its nearest existing ancestor must be
    a writable folder, and a file output must not be an existing folder (nor the reverse)."""
    path = Path(path)
    if path.exists():
        if folder and not path.is_dir():
            raise UserError(f"{what} {path} is a file, not a folder; choose another path")
        if not folder and path.is_dir():
            raise UserError(f"{what} {path} is a folder, not a file; give a file path")
    parent = path if folder and path.exists() else path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"cannot write {what} {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(
            f"cannot write {what} {path}: {parent} is not writable; choose another path"
        )
    return path


def lock_path(path: Path, folder: bool) -> Path:
    """Where the lock of ``path`` lives: inside a folder, beside a file."""
    return path / ".lock" if folder else path.with_name(path.name + ".lock")


@contextlib.contextmanager
def hold(path: str | Path, *, what: str = "output", folder: bool = False) -> Iterator[Path]:
    """Hold ``path`` for this process while the block runs; a second holder is refused."""
    path = Path(path)
    check_writable(path, what=what, folder=folder)
    if folder:
        path.mkdir(parents=True, exist_ok=True)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
    lock = lock_path(path, folder)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
            raise UserError(
                f"{what} {path} is in use by process {holder}; wait for it to finish, "
                "or stop it, or choose another path"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield path
    finally:
        os.close(fd)  # closing the descriptor releases the lock
