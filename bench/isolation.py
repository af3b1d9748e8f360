"""Run plugin code in a supervised child process, so that its crash, exit or hang is a result, not the end of the run.

:func:`call_in_child` forks (the child inherits every module and compiled
kernel the supervisor has already loaded, so it starts in milliseconds), runs a
callable there and reads back the bytes it returns through a pipe. Whatever the
child does to itself (a segfault, ``os._exit``, an endless loop, a changed
working directory or numpy error state) stays in the child: the supervisor
gets the bytes or a :class:`ChildFailure` saying what happened, and kills a
child that overruns its time limit. The child's standard output goes to the
supervisor's standard error, so a printing plugin cannot corrupt machine-readable
output, and the child dies with its supervisor.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import select
import signal
import struct
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Callable

import numpy as np

_HEADER = struct.Struct("<cQ")  # kind (b"R" result, b"X" exception) and payload length
_PR_SET_PDEATHSIG = 1
# exit status of a child whose callable raised (the message comes through the pipe)
_RAISED = 70


@dataclass(frozen=True)
class ChildFailure:
    """The child returned no result: ``message`` says why (a signal, an exit code, a timeout, an exception)."""

    message: str


def call_in_child(fn: Callable[..., bytes], *args, timeout: float | None) -> bytes | ChildFailure:
    """``fn(*args)`` in a forked child process, within ``timeout`` seconds (None: no limit).

    Returns the bytes ``fn`` returned, or a :class:`ChildFailure`: "worker died:
    signal 11 (SIGSEGV)", "worker died: exit code 3", "timed out after 5 s", or
    the exception ``fn`` raised. A child that overruns is killed. If the caller
    is interrupted while waiting (Ctrl-C), the child is killed and the
    interruption propagates.
    """
    for stream in (sys.stdout, sys.stderr):  # else the child would inherit and repeat buffered output
        with contextlib.suppress(Exception):
            stream.flush()
    read_end, write_end = os.pipe()
    supervisor = os.getpid()
    gc.freeze()  # the child's collector then leaves the inherited objects alone, sparing their pages a copy
    # a Ctrl-C during fork() would interrupt the interpreter's own after-fork handlers and be lost: it waits until after
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        pid = os.fork()
        if pid == 0:  # the child: never returns
            os.close(read_end)
            _child_main(write_end, supervisor, fn, args, blocked)
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        raise
    finally:
        if os.getpid() == supervisor:
            gc.unfreeze()
            os.close(write_end)
    start = time.monotonic()
    try:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)  # a Ctrl-C held back lands here, and the child is killed
        data = _read_all(read_end, None if timeout is None else start + timeout)
        if data is None:
            _kill(pid)
            return ChildFailure(f"timed out after {timeout:g} s")
        status = _reap(pid)
    except BaseException:
        _kill(pid)
        raise
    finally:
        os.close(read_end)
    return _decode(data, status)


def _decode(data: bytes, status: int) -> bytes | ChildFailure:
    if len(data) >= _HEADER.size:
        kind, size = _HEADER.unpack_from(data)
        body = data[_HEADER.size:]
        if len(body) == size:
            if kind == b"R" and status == 0:
                return body
            if kind == b"X":
                return ChildFailure(body.decode(errors="replace"))
    if os.WIFSIGNALED(status):
        number = os.WTERMSIG(status)
        try:
            name = f" ({signal.Signals(number).name})"
        except ValueError:
            name = ""
        return ChildFailure(f"worker died: signal {number}{name}")
    return ChildFailure(f"worker died: exit code {os.waitstatus_to_exitcode(status)}")


def _read_all(fd: int, deadline: float | None) -> bytes | None:
    """Everything written to ``fd`` until its writer closes it; None at the deadline."""
    chunks = []
    while True:
        wait = None if deadline is None else max(0.0, deadline - time.monotonic())
        ready, _, _ = select.select([fd], [], [], wait)
        if not ready:
            return None
        chunk = os.read(fd, 1 << 20)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)


def _reap(pid: int) -> int:
    while True:
        try:
            return os.waitpid(pid, 0)[1]
        except InterruptedError:  # pragma: no cover - retried by Python since 3.5, kept for safety
            continue


def _kill(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError, ChildProcessError):
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)


def _child_main(write_end: int, supervisor: int, fn, args, mask) -> None:
    code = 0
    try:
        die_with_parent(supervisor)
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the supervisor's to handle, not a plugin's error
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.close(devnull)
        os.dup2(2, 1)  # the plugin's stdout (Python's and C's) goes to stderr
        try:
            kind, body = b"R", fn(*args)
        except BaseException as exc:  # noqa: BLE001 - everything the callable raises is reported
            kind, body, code = b"X", f"{type(exc).__name__}: {exc}".encode(), _RAISED
        _write_all(write_end, _HEADER.pack(kind, len(body)) + body)
    except BaseException:  # noqa: BLE001 - the child must never return into the supervisor's code
        code = _RAISED
        with contextlib.suppress(BaseException):
            traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(BaseException):
                stream.flush()
        os._exit(code)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
    os.close(fd)


def init_worker(parent: int) -> None:
    """Initializer of a pool worker: it exits when the run's main process ``parent`` dies, and leaves Ctrl-C to it."""
    die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def die_with_parent(parent: int) -> None:
    """Make this process exit when ``parent`` (its parent process) does.

    On Linux the kernel sends SIGKILL (``PR_SET_PDEATHSIG``); elsewhere a daemon
    thread polls the parent's pid. A parent that is already gone ends this
    process at once.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        armed = libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        armed = False
    if os.getppid() != parent:
        os._exit(1)
    if not armed:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _watch_parent(parent: int) -> None:  # pragma: no cover - Linux uses PR_SET_PDEATHSIG
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


@contextlib.contextmanager
def preserved_global_state():
    """Restore numpy's error state and the working directory after the block, whatever it did to them."""
    errors = np.geterr()
    cwd = os.getcwd()
    try:
        yield
    finally:
        np.seterr(**errors)
        with contextlib.suppress(OSError):
            os.chdir(cwd)
