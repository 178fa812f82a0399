"""Output paths: checked before the work starts, and held by one writer at a time.

``check_writable`` fails at once, with one clear message, where a command would otherwise
do all its work and then die writing the result: a name longer than the file system takes,
a folder that cannot be made or written, a file where a folder is meant (or the reverse),
or a place inside a folder that another process holds. ``hold`` takes an OS lock
(``fcntl.flock`` on a lock file beside the output) that the kernel releases when the holding
process dies, so a killed run never leaves a stale lock; a second writer is refused, told
which process holds the output. ``check_new`` refuses, before the work, a file that exists
unless ``--force`` allows it.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from swarm_mj.errors import UserError, WriteError

NAME_MAX = 255
"""The longest file name (one path component, in bytes) where the file system does not say."""
_HELD: set[Path] = set()
"""The folders and files this process holds (``hold``): it may write inside them."""


def check_name_lengths(path: str | Path, *, what: str = "output") -> Path:
    """Refuse a path with a component longer than the file system takes (``ENAMETOOLONG``
    would otherwise come from deep inside the work, or from a mere ``exists()``)."""
    path = Path(path)
    try:
        limit = os.pathconf(_existing_ancestor(path), "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = NAME_MAX
    for part in path.parts:
        size = len(os.fsencode(part))
        if size > limit:
            raise UserError(
                f"cannot write {what} {path}: the name {part[:24]}... is {size} bytes, "
                f"longer than the {limit} a file name may have here; choose a shorter name"
            )
    return path


def _existing_ancestor(path: Path) -> Path:
    """The nearest ancestor of ``path`` that exists (stat errors count as missing)."""
    for parent in (path, *path.parents):
        try:
            os.stat(parent)
            return parent
        except OSError:
            continue
    return Path(".")


def check_not_held(path: str | Path, *, what: str = "output") -> Path:
    """Refuse a path inside a folder (or at a file) that another process holds with
    ``hold``: that folder has one writer, and it is not this command."""
    path = Path(path).absolute()
    for place in (path, *path.parents):
        lock = place / ".lock" if place.is_dir() else place.with_name(place.name + ".lock")
        if place in _HELD or not lock.is_file():
            continue
        try:
            fd = os.open(lock, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
            raise UserError(
                f"cannot write {what} {path}: {place} is in use by process {holder}; wait "
                "for it to finish, or choose a path outside it"
            ) from None
        finally:
            os.close(fd)  # closing releases the probe's shared lock
    return path


def check_new(path: str | Path, *, force: bool, what: str = "output", flag: str = "--out") -> Path:
    """Refuse, before the work, to replace an existing file unless ``force`` (``--force``)."""
    path = Path(path)
    if path.exists() and not force:
        raise UserError(
            f"{what} {path} exists; pass --force to overwrite it or choose another {flag}"
        )
    return path


def check_writable(path: str | Path, *, what: str = "output", folder: bool = False) -> Path:
    """Refuse at once an output that cannot be written: no name too long, its nearest
    existing ancestor a writable folder, not inside a folder another process holds, and a
    file output not an existing folder (nor the reverse)."""
    path = check_name_lengths(path, what=what)
    check_not_held(path, what=what)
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


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Write to a temporary sibling then rename, so a kill never leaves a torn file; a write
    that fails (a full disk, Ctrl-C) removes the sibling and leaves ``path`` as it was, and
    a refusal of the machine becomes a ``WriteError`` naming the file."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise WriteError(exc, path) from exc
        raise


def lock_path(path: Path, folder: bool) -> Path:
    """Where the lock of ``path`` lives: inside a folder, beside a file."""
    return path / ".lock" if folder else path.with_name(path.name + ".lock")


@contextlib.contextmanager
def hold(path: str | Path, *, what: str = "output", folder: bool = False) -> Iterator[Path]:
    """Hold ``path`` for this process while the block runs; a second holder is refused."""
    path = Path(path)
    check_writable(path, what=what, folder=folder)
    try:
        (path if folder else path.parent).mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a file system that refuses it (/proc, a full disk, ...)
        raise UserError(
            f"cannot create the folder of {what} {path} ({err.strerror or err}); choose a "
            "path in a folder you can write"
        ) from None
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
        held = path.absolute()
        _HELD.add(held)
        try:
            yield path
        finally:
            _HELD.discard(held)
    finally:
        os.close(fd)  # closing the descriptor releases the lock
