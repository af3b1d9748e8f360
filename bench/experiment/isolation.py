"""Run plugin code in a supervised child process, so that its crash, exit or hang is a result, not the end of the run.

:func:`call_in_child` forks (the child inherits every module and compiled
kernel the supervisor has already loaded, so it starts in milliseconds), runs a
callable there and reads back the bytes it returns through a pipe; a
:class:`CaseServer` is such a child kept for call after call, replaced when a
call fails. Whatever a call does to its process (a segfault, ``os._exit``, an
endless loop) ends only that child: the supervisor gets the bytes or a
:class:`ChildFailure` saying what happened, and kills a child that overruns
its time limit. The numpy error state and the working directory are restored
after every call. The child's standard output goes to the supervisor's
standard error, so a printing plugin cannot corrupt machine-readable output,
and the child dies with its supervisor.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import os
import pickle
import select
import signal
import struct
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass


from bench.tuning.run_tuner import preserved_global_state, traceback_tail

_HEADER = struct.Struct("<cQ")  # kind (b"Q" request, b"R" result, b"X" exception) and payload length
_PR_SET_PDEATHSIG = 1
# exit status of a child whose callable raised (the message comes through the pipe)
_RAISED = 70


@dataclass(frozen=True)
class ChildFailure:
    """The child returned no result: ``message`` says why (a signal, an exit code, a timeout, an exception).

    ``traceback`` holds the last frames of the exception's traceback (see :func:`traceback_tail`), else ''.
    """

    message: str
    traceback: str = ""


def _exception_body(exc: BaseException) -> bytes:
    """What a child sends for an exception: its one-line message and its traceback's tail."""
    return json.dumps({"message": f"{type(exc).__name__}: {exc}", "traceback": traceback_tail(exc)}).encode()


def _exception_failure(body: bytes) -> ChildFailure:
    answer = json.loads(body.decode(errors="replace"))
    return ChildFailure(answer["message"], answer["traceback"])


def call_in_child(fn: Callable[..., bytes], *args, timeout: float | None) -> bytes | ChildFailure:
    """``fn(*args)`` in a forked child process, within ``timeout`` seconds (None: no limit).

    Returns the bytes ``fn`` returned, or a :class:`ChildFailure`: "worker died:
    signal 11 (SIGSEGV)", "worker died: exit code 3", "timed out after 5 s", or
    the exception ``fn`` raised. A child that overruns is killed. If the caller
    is interrupted while waiting (Ctrl-C), the child is killed and the
    interruption propagates.
    """
    _flush_streams()  # else the child would inherit and repeat buffered output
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
        body = data[_HEADER.size :]
        if len(body) == size:
            if kind == b"R" and status == 0:
                return body
            if kind == b"X":
                return _exception_failure(body)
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
    chunks: list[bytes] = []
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


def _become_child(supervisor: int, mask) -> None:
    """Set-up of a fresh child: it dies with its supervisor, ignores Ctrl-C, reads nothing, prints to stderr."""
    die_with_parent(supervisor)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the supervisor's to handle, not a plugin's error
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    os.dup2(2, 1)  # the plugin's stdout (Python's and C's) goes to stderr


def _child_main(write_end: int, supervisor: int, fn, args, mask) -> None:
    code = 0
    try:
        _become_child(supervisor, mask)
        try:
            kind, body = b"R", fn(*args)
        except BaseException as exc:  # noqa: BLE001 - everything the callable raises is reported
            kind, body, code = b"X", _exception_body(exc), _RAISED
        _write_all(write_end, _HEADER.pack(kind, len(body)) + body)
    except BaseException:  # noqa: BLE001 - the child must never return into the supervisor's code
        code = _RAISED
        with contextlib.suppress(BaseException):
            traceback.print_exc()
    finally:
        _flush_and_exit(code)


def _flush_streams() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(BaseException):
            stream.flush()


def _flush_and_exit(code: int) -> None:
    """End a child without running the supervisor's clean-up: flush what it printed, then ``os._exit``."""
    _flush_streams()
    os._exit(code)


def _write_all(fd: int, data: bytes, *, close: bool = True) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]
    if close:
        os.close(fd)


class CaseServer:
    """A child process that runs callables for its supervisor one at a time, replaced whenever it fails.

    Forking once and reusing the child spares every case the fork and the
    copy-on-write faults of a fresh process (:func:`call_in_child` pays them
    per call); the isolation is the same where it matters: a call that
    crashes, exits or overruns takes down only this child, whose call then
    gives a :class:`ChildFailure`, and the next call gets a fresh child.
    Each call runs inside :func:`preserved_global_state`, so the numpy error
    state and the working directory do not carry over from one call to the next.
    The callable and its arguments travel to the child pickled (from the
    supervisor, which trusts them); only bytes come back.
    """

    def __init__(self) -> None:
        self._pid: int | None = None
        self._to_child = self._from_child = -1

    def call(self, fn: Callable[..., bytes], *args, timeout: float | None) -> bytes | ChildFailure:
        """``fn(*args)`` in the child within ``timeout`` seconds; see :func:`call_in_child` for the failures."""
        request = pickle.dumps((fn, args))
        if self._pid is None:
            self._start()
        deadline = None if timeout is None else time.monotonic() + timeout
        try:
            try:
                _write_all(self._to_child, _HEADER.pack(b"Q", len(request)) + request, close=False)
                answer = _read_frame(self._from_child, deadline)
            except (BrokenPipeError, EOFError):
                answer = None
            if answer == "timeout":
                self.close(kill=True)
                return ChildFailure(f"timed out after {timeout:g} s")
        except BaseException:
            self.close(kill=True)
            raise
        if answer is None:  # the child died: its exit status says how
            return _decode(b"", self.close(kill=False))
        kind, body = answer
        return body if kind == b"R" else _exception_failure(body)

    def close(self, *, kill: bool = True) -> int:
        """Stop the child (at once with ``kill``, else when it sees its input closed); returns its wait status."""
        if self._pid is None:
            return 0
        pid, self._pid = self._pid, None
        for fd in (self._to_child, self._from_child):
            with contextlib.suppress(OSError):
                os.close(fd)
        if kill:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        try:
            return _reap(pid)
        except ChildProcessError:
            return 0

    def _start(self) -> None:
        _flush_streams()
        requests_r, requests_w = os.pipe()
        answers_r, answers_w = os.pipe()
        supervisor = os.getpid()
        gc.freeze()
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            pid = os.fork()
            if pid == 0:  # the child: never returns
                os.close(requests_w)
                os.close(answers_r)
                _serve(requests_r, answers_w, supervisor, blocked)
        finally:
            if os.getpid() == supervisor:
                gc.unfreeze()
                os.close(requests_r)
                os.close(answers_w)
                signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        self._pid, self._to_child, self._from_child = pid, requests_w, answers_r


def _serve(requests: int, answers: int, supervisor: int, mask) -> None:
    code = 0
    try:
        _become_child(supervisor, mask)
        while True:
            frame = _read_frame(requests, None)
            if frame is None:  # the supervisor closed the pipe: done
                break
            try:
                fn, args = pickle.loads(frame[1])
                with preserved_global_state():
                    kind, body = b"R", fn(*args)
            except BaseException as exc:  # noqa: BLE001 - everything the callable raises is reported
                kind, body = b"X", _exception_body(exc)
            _flush_streams()
            _write_all(answers, _HEADER.pack(kind, len(body)) + body, close=False)
    except BaseException:  # noqa: BLE001 - the child must never return into the supervisor's code
        code = _RAISED
        with contextlib.suppress(BaseException):
            traceback.print_exc()
    finally:
        _flush_and_exit(code)


def _read_exactly(fd: int, n: int, deadline: float | None) -> bytes | str | None:
    """``n`` bytes from ``fd``; None at end of file, ``"timeout"`` at the deadline."""
    chunks, missing = [], n
    while missing:
        wait = None if deadline is None else max(0.0, deadline - time.monotonic())
        ready, _, _ = select.select([fd], [], [], wait)
        if not ready:
            return "timeout"
        chunk = os.read(fd, min(missing, 1 << 20))
        if not chunk:
            return None
        chunks.append(chunk)
        missing -= len(chunk)
    return b"".join(chunks)


def _read_frame(fd: int, deadline: float | None):
    """One ``(kind, body)`` frame from ``fd``; None at end of file, ``"timeout"`` at the deadline."""
    head = _read_exactly(fd, _HEADER.size, deadline)
    if not isinstance(head, bytes):
        return head
    kind, size = _HEADER.unpack(head)
    body = _read_exactly(fd, size, deadline)
    return (kind, body) if isinstance(body, bytes) else body


SAFE_PATH = "PYTHONSAFEPATH"


@contextlib.contextmanager
def no_working_directory_imports(n_jobs: int):
    """While open, a new Python child (loky starts its workers and resource tracker with ``python -m``/``-c``) does
    not put the working directory first on ``sys.path``: a ``random.py`` in the folder a run is started from would
    otherwise run in every worker. The workers then take the supervisor's ``sys.path``, as before.

    Yields the variable's value before, which a worker restores (:func:`init_worker`) so that the Python
    processes a plugin starts see the environment they would have. With ``n_jobs`` 1 no interpreter starts (the
    cases run in forks of this process) and nothing changes.
    """
    saved = os.environ.get(SAFE_PATH)
    if n_jobs > 1:
        os.environ[SAFE_PATH] = "1"
    try:
        yield saved
    finally:
        restore_safe_path(saved)


def restore_safe_path(saved: str | None) -> None:
    """Set ``PYTHONSAFEPATH`` back to ``saved`` (None: unset)."""
    if saved is None:
        os.environ.pop(SAFE_PATH, None)
    else:
        os.environ[SAFE_PATH] = saved


def settle_worker(safe_path: str | None) -> None:
    """Settle a worker of the run's own loky pool (:func:`init_worker`) or Dask LocalCluster
    (:class:`bench.experiment.dask_setup.LocalWorkerSetup`): it leaves Ctrl-C to the run, which closes the pool, and
    has the environment's ``PYTHONSAFEPATH`` as it was before the pool started (``safe_path``)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    restore_safe_path(safe_path)


def init_worker(parent: int, safe_path: str | None) -> None:
    """Initializer of a loky pool worker: it exits when the run's main process ``parent`` dies, and is settled
    (:func:`settle_worker`)."""
    die_with_parent(parent)
    settle_worker(safe_path)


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
