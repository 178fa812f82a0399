"""The one user-error type of the project.

Every problem a user can fix (a bad flag, config value, robot file, codec, recording or
output path) raises ``UserError`` or a subclass, with one message that names the problem and
the fix. The command line (``swarm_mj/cli.py``) prints it as one line and exits with 2; any
other exception is a bug and keeps its traceback.

It subclasses ``ValueError`` so that code and tests written against the older
``ValueError``s of the library keep working.
"""

from __future__ import annotations

import _thread
import contextlib
import errno
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any


class UserError(ValueError):
    """A bad input the user can fix: one message naming the problem and the fix."""


class UnknownKeyError(UserError, TypeError):
    """An unknown config key (also a ``TypeError``, as an unexpected keyword argument is)."""


EXIT_USER_ERROR = 2
"""The exit status of every command for a ``UserError``."""


class ConfigError(UserError):
    """A config value outside its meaning: the message names the field, the value and the
    valid range."""


EXIT_INTERRUPTED = 130
"""The exit status of every command stopped by Ctrl-C (128 + SIGINT, as shells report it)."""

_FIXES = {
    errno.ENOSPC: "free some space and run it again",
    errno.EDQUOT: "free some space (the disk quota is used up) and run it again",
    errno.ENAMETOOLONG: "choose a shorter name",
    errno.EACCES: "choose a path you may write",
    errno.EPERM: "choose a path you may write",
    errno.EROFS: "choose a path on a writable file system",
    errno.ENOENT: "check the path",
    errno.ENOTDIR: "a part of the path is a file, not a folder: check the path",
    errno.EISDIR: "give a file path, not a folder",
}


def machine_message(err: OSError, doing: str = "") -> str:
    """One line for an operating-system failure (full disk, name too long, no permission):
    what was being done (default: the path), what failed, and what to do."""
    what = err.strerror or str(err) or type(err).__name__
    doing = doing or (str(err.filename) if err.filename else "")
    fix = _FIXES.get(err.errno or 0, "check the path and the machine, then run it again")
    return f"{doing + ': ' if doing else ''}{what}; {fix}"


class WriteError(UserError):
    """The machine refused a write (full disk, quota, permission): the file being replaced is
    as it was, the temporary file is removed, and the message names the path and the fix."""

    def __init__(self, err: OSError, path, doing: str = "writing"):
        self.errno, self.path = err.errno, path
        super().__init__(machine_message(err, f"{doing} {path}"))


def _interrupt_main_soon(pending: list[int]) -> None:
    time.sleep(0.001)  # the main thread is out of the hook by then, in the code it ran
    pending.pop()
    _thread.interrupt_main()  # SIGINT again, raised in the main thread


@contextlib.contextmanager
def ctrl_c_never_lost() -> Iterator[None]:
    """While the block runs, a Ctrl-C is never lost: Python raises ``KeyboardInterrupt``
    wherever the main thread happens to be, and when that is a weakref callback, a
    ``__del__`` or a garbage-collector callback (importlib runs one at the end of every
    import) it only prints "Exception ignored in ..." and drops it; the program goes on
    as if no Ctrl-C had come (a ``record --episodes 9999`` records them all). This hook
    raises a dropped ``KeyboardInterrupt`` again in the main thread, once, from a thread
    of its own (raised in the hook it would be dropped again), and prints nothing; every
    other unraisable exception goes to the hook that was there. One still on its way
    when the block ends is waited for, so it is raised inside the block."""
    previous = sys.unraisablehook
    pending: list[int] = []

    def hook(unraisable: Any) -> None:
        if isinstance(unraisable.exc_type, type) and issubclass(
            unraisable.exc_type, KeyboardInterrupt
        ):
            pending.append(1)
            _thread.start_new_thread(_interrupt_main_soon, (pending,))
        else:
            previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        if sys.unraisablehook is hook:
            sys.unraisablehook = previous
        for _ in range(100):  # 0.1 s at most; the interrupt ends the sleep
            if not pending:
                break
            time.sleep(0.001)


def command_started() -> str | None:
    """The name of this project's command that the interpreter was started as, as its
    messages name it (``swarm-mj``, or ``python -m MODULE`` of a module of ``swarm_mj`` or
    ``training``), or None for any other program (one that imports swarm_mj itself)."""
    if sys.argv and sys.argv[0].rsplit("/", 1)[-1] == "swarm-mj":
        return "swarm-mj"
    argv = getattr(sys, "orig_argv", [])
    if sys.argv[:1] == ["-m"] and "-m" in argv[:-1]:  # while ``-m`` imports its packages
        module = argv[argv.index("-m") + 1]
        if module == "swarm_mj.cli":
            return "swarm-mj"
        if module.split(".")[0] in ("swarm_mj", "training"):
            return f"python -m {module}"
    return None


def _report_a_stray_ctrl_c(prog: str) -> None:
    """From a command's first imports on, a ``KeyboardInterrupt`` that reaches the top level
    (one that lands between two guarded stretches: ``swarm_mj``'s imports done and the
    command's ``run_reporting`` not yet in place) ends it with one line and exit 130 rather
    than a traceback and death by SIGINT. Python calls ``sys.excepthook`` before it raises
    SIGINT again for an unhandled ``KeyboardInterrupt``, so the exit status is set there."""
    if getattr(sys.excepthook, "_swarm_mj_prog", None) is not None:
        return
    previous = sys.excepthook

    def hook(exc_type: type[BaseException], exc: BaseException, tb: Any) -> None:
        if not issubclass(exc_type, KeyboardInterrupt):
            return previous(exc_type, exc, tb)
        print(f"{prog}: interrupted (Ctrl-C); what was written before is kept", file=sys.stderr)
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(EXIT_INTERRUPTED)

    hook._swarm_mj_prog = prog  # type: ignore[attr-defined]
    sys.excepthook = hook


def _handled_ctrl_c() -> None:
    """Tell the interpreter that the Ctrl-C was handled. A ``KeyboardInterrupt`` that once
    passed through code a C extension ran with ``PyRun_String`` (pybind11's ``py::exec``
    does) sets CPython's ``_Py_UnhandledKeyboardInterrupt`` for good, even when Python code
    catches it later; at exit CPython then kills the process by SIGINT in place of the
    exit status 130 the command chose. Clearing the flag where the command handles the
    Ctrl-C keeps that status; an interpreter without the flag is left alone."""
    import ctypes

    try:
        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 0
    except (AttributeError, ValueError):  # not CPython, or a build without the symbol
        pass


@contextlib.contextmanager
def command_imports() -> Iterator[None]:
    """Around the seconds of imports at the top of ``swarm_mj`` and ``training``: a Ctrl-C
    in them ends a starting command of this project (``command_started``) as
    ``run_reporting`` ends one, one line and exit 130 (its ``run_reporting`` is not in place
    yet); any other program gets its ``KeyboardInterrupt``. One Python would drop there (see
    ``ctrl_c_never_lost``) is raised again inside the block, and one that a C extension's
    import turned into an ``ImportError`` (numpy's does) still counts as the Ctrl-C."""
    seen: list[int] = []
    previous = signal.getsignal(signal.SIGINT)
    # only Python's own handler, in the thread that gets signals
    watch = previous is signal.default_int_handler and (
        threading.current_thread() is threading.main_thread()
    )

    def interrupt(signum: int, frame: Any) -> None:
        seen.append(signum)
        signal.default_int_handler(signum, frame)

    if watch:
        signal.signal(signal.SIGINT, interrupt)
    started = command_started()
    if started is not None:
        _report_a_stray_ctrl_c(started)
    try:
        with ctrl_c_never_lost():
            yield
    except (KeyboardInterrupt, ImportError) as err:
        prog = command_started()  # inside a package's import ``-m`` still shows in argv
        if prog is None or (isinstance(err, ImportError) and not seen):
            raise
        print(f"{prog}: interrupted (Ctrl-C) while starting; nothing was written", file=sys.stderr)
        _handled_ctrl_c()
        raise SystemExit(EXIT_INTERRUPTED) from None
    finally:
        if watch and signal.getsignal(signal.SIGINT) is interrupt:
            signal.signal(signal.SIGINT, previous)


def run_reporting(prog: str, call, *, user_errors: tuple[type[BaseException], ...] = ()) -> int:
    """``call()``'s exit status, with what a user can act on reported as one line on stderr:
    a ``UserError`` (or one of ``user_errors``) or a failure of the machine (``OSError``)
    exits 2, Ctrl-C exits 130 (even one that lands where Python would drop it: see
    ``ctrl_c_never_lost``); anything else is a bug and keeps its traceback."""
    caught: tuple[type[BaseException], ...] = (UserError, *user_errors)
    try:
        with ctrl_c_never_lost():
            return call() or 0
    except KeyboardInterrupt:
        print(
            f"{prog}: interrupted (Ctrl-C); what was written before is kept, and a run "
            "goes on with --resume",
            file=sys.stderr,
        )
        _handled_ctrl_c()
        return EXIT_INTERRUPTED
    except caught as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return EXIT_USER_ERROR
    except OSError as err:
        print(f"{prog}: error: {machine_message(err)}", file=sys.stderr)
        return EXIT_USER_ERROR
