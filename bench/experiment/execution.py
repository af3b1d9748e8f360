"""Where the cases of a run execute: a local loky pool or Dask, each case supervised in a child process.

A worker (a loky process or a Dask worker) runs its cases in a forked child,
its case server (:mod:`bench.experiment.isolation`), one at a time within the
experiment's ``case_timeout``: a plugin that segfaults, calls ``os._exit`` or
never returns costs its own case an ``error`` row and that child, which the
next case replaces; the numpy error state and working directory are restored
after every case. On loky the worker stores the finished case
itself, so Ctrl-C or a kill of the main process loses no finished case; on Dask
(whose workers may be on other machines) the client stores each case as it
arrives and, on Ctrl-C, every case that had finished. Loky workers exit when
the main process dies.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bench.model.errors import RunAborted, UsageError, digit_count, shown_path
from bench.experiment.isolation import CaseServer, ChildFailure, init_worker, no_working_directory_imports

# consecutive pool failures (a worker process itself died, or the pool stalled) with no task finished: the run gives up
MAX_POOL_RESTARTS = 3
# a Dask run with no worker (or no scheduler connection) for this long stops with one line
NO_WORKERS_TIMEOUT_S = 60.0
# how often the Dask client checks on its workers while waiting for cases
DASK_POLL_S = 2.0
# a reference computation may take this many case timeouts (it evaluates about 22 budgets' worth of candidates)
REFERENCE_TIMEOUT_CASES = 25
# a local pool may finish no task for this long past its longest task's own limit (a worker's start, the pickling)
POOL_STALL_SLACK_S = 20.0
# (plant spec, tuner class, scenario) whose kernels and caches this (case server) process has loaded
_warm: set[tuple[str, str, str]] = set()
# each worker thread's case server
_servers = threading.local()


# --------------------------------------------------------------------------- one supervised case


def supervised_case(case, exp) -> tuple[dict, np.ndarray]:
    """``run_case`` in this thread's case server within ``exp.case_timeout``; a crash or a timeout is an ``error`` row."""
    from bench.experiment.runner import case_row, error_record

    start = time.perf_counter()
    out = case_server().call(_served_case, case, exp, timeout=task_timeout(exp, reference=False))
    if isinstance(out, ChildFailure):
        row = case_row(case, exp) | error_record(out.message, out.traceback, case.controller or "")
        row["wall_time_s"] = time.perf_counter() - start
        return row, np.empty(0)
    return decode_case(out)


def case_server() -> CaseServer:
    """This thread's :class:`~bench.experiment.isolation.CaseServer` (one per worker thread, started on first use)."""
    server = getattr(_servers, "server", None)
    if server is None:
        server = _servers.server = CaseServer()
    return server


def close_case_server() -> None:
    """Stop this thread's case server (at the end of a run, so no plugin state outlives it)."""
    server = getattr(_servers, "server", None)
    if server is not None:
        server.close(kill=False)


def _served_case(case, exp) -> bytes:
    """One case in the case server: the kernels and caches it needs (kept for the next cases), then the case."""
    from bench.experiment.runner import run_case

    _warm_this_process(case, exp)
    row, history = run_case(case, exp)
    return encode_case(row, history)


def _warm_this_process(case, exp) -> None:
    from bench.model.registry import lookup
    from bench.experiment.runner import warm_kernels

    with contextlib.suppress(Exception):  # a plant or tuner that fails here fails again in its case, as its error
        cls = lookup("tuner", case.tuner)
        key = (case.plant, cls.__name__, exp.scenario)
        if key not in _warm:
            _warm.add(key)
            inst = exp.instance(case.plant)
            warm_kernels(inst, cls.controller, exp.scenario)
            cls.warm(inst)


def encode_case(row: dict, history) -> bytes:
    """A case's row and history as bytes of data only: a JSON line, then the history as little-endian float64."""
    return json.dumps(row, default=_plain).encode() + b"\n" + np.asarray(history, dtype="<f8").tobytes()


def decode_case(data: bytes) -> tuple[dict, np.ndarray]:
    """The inverse of :func:`encode_case`."""
    head, _, tail = data.partition(b"\n")
    return json.loads(head), np.frombuffer(tail, dtype="<f8").astype(float)


def _plain(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def store_case(case, exp, cases_dir: Path):
    """Run a case supervised and store it (on a loky worker); returns the case."""
    from bench.experiment.run_folder import save_case

    row, history = supervised_case(case, exp)
    save_case(cases_dir, case, row, history)
    return case


# --------------------------------------------------------------------------- loky


def local_jobs(n_jobs: int, *, quiet: bool = False) -> int:
    """``n_jobs`` capped at this machine's cores (a local pool or Dask LocalCluster gains nothing beyond them), with a
    note when capped (none when ``quiet``)."""
    from joblib import cpu_count

    cores = max(1, cpu_count())
    if n_jobs > cores:
        if not quiet:
            asked = n_jobs if n_jobs < 10**12 else digit_count(n_jobs)  # a config's 10**400 is not spelt out
            print(f"tunebench: note: n_jobs {asked} capped at {cores}, the cores of this machine "
                  "(a Dask scheduler's workers, --backend dask --scheduler, may be more)", file=sys.stderr)  # fmt: skip
        return cores
    return n_jobs


def run_local(todo: list, exp, cases_dir: Path, n_jobs: int, progress: Callable[[], None], references=()) -> dict:
    """Run ``todo`` on a loky pool of ``n_jobs`` (in this process's children for 1); workers store each case.

    ``references``: ``(slot, task)`` of the reference costs to compute
    in the same pool (:func:`bench.experiment.reference.missing`), ahead of the cases, so
    that no core waits for a second pool after the cases; each is put in the
    user cache as it arrives. Returns slot -> reference.

    One case per task (joblib's automatic batches would group a few dozen
    consecutive cases of one tuner, and the slowest tuners' batches then run
    alone at the end). A worker process that dies (not a case's child: that is
    an error row), or a pool that finishes no task for longer than any task may
    take (:func:`pool_stall_timeout`: a worker frozen, a completion lost), costs
    the pool a restart and the unfinished tasks a second try.
    """
    from multiprocessing import TimeoutError as PoolStalled

    from joblib import Parallel, delayed
    from joblib.externals.loky.process_executor import TerminatedWorkerError

    from bench.experiment.reference import store_computed

    computed: dict = {}
    restarts = 0
    while todo or len(computed) < len(references):
        stored = 0
        tasks = [delayed(reference_task)(slot, task, exp) for slot, task in references if slot not in computed]
        stall = pool_stall_timeout(exp, references=bool(tasks)) if n_jobs > 1 else None  # 1: no pool, in this process
        tasks += [delayed(store_case)(case, exp, cases_dir) for case in todo]
        try:
            with no_working_directory_imports(n_jobs) as safe_path, Parallel(n_jobs=n_jobs, return_as="generator_unordered",
                      batch_size=1, initializer=init_worker, initargs=(os.getpid(), safe_path), timeout=stall) as parallel:  # fmt: skip
                for out in parallel(tasks):
                    stored += 1
                    if isinstance(out, tuple):  # a reference: (slot, Reference)
                        computed[out[0]] = out[1]
                        store_computed(*out)
                    else:
                        progress()
            return computed
        except (TerminatedWorkerError, PoolStalled) as exc:
            restarts = 0 if stored else restarts + 1
            todo = [c for c in todo if not (cases_dir / c.file_name).exists()]
            if isinstance(exc, TerminatedWorkerError):
                what, again = f"a worker process died ({first_line(exc)})", f"worker processes keep dying ({first_line(exc)})"
            else:
                what = again = f"the worker pool finished no task in {stall:g} s"
            if restarts >= MAX_POOL_RESTARTS:
                left = [f"{len(todo)} case(s) not run"] * bool(todo or not references)
                left += [f"{len(references) - len(computed)} reference(s) not computed"] * (len(computed) < len(references))
                raise RunAborted(f"{again}; {' and '.join(left)}") from None
            print(f"tunebench: {what}; restarting the pool", file=sys.stderr)
    return computed


def task_timeout(exp, *, reference: bool) -> float | None:
    """The limit of one supervised task: a case's ``case_timeout``, a reference's :data:`REFERENCE_TIMEOUT_CASES`
    times it; None without a case timeout."""
    if exp.case_timeout is None:
        return None
    return (REFERENCE_TIMEOUT_CASES if reference else 1) * exp.case_timeout


def pool_stall_timeout(exp, *, references: bool) -> float | None:
    """Seconds a local pool may finish no task before it counts as stopped; None without a case timeout.

    Every task is one supervised call within its own limit (:func:`task_timeout`), so a pool that finishes none
    for longer than the longest limit plus :data:`POOL_STALL_SLACK_S` is not computing.
    """
    longest = task_timeout(exp, reference=references)
    return None if longest is None else longest + POOL_STALL_SLACK_S


def reference_task(slot: str, task, exp):
    """The reference of a block's :class:`~bench.experiment.reference.Task`, computed in this worker's case server;
    returns ``(slot, Reference)``.

    A crash or an overrun of the plant's code is a reference with a NaN cost and
    the message, as an exception is (:func:`bench.experiment.reference.safe_compute`).
    """
    from bench.experiment.reference import Reference

    out = case_server().call(_served_reference, task, exp.scenario, timeout=task_timeout(exp, reference=True))
    if isinstance(out, ChildFailure):
        return slot, Reference(float("nan"), float("nan"), float("nan"), 0, out.message)
    return slot, Reference(**json.loads(out))


def _served_reference(task, scenario: str) -> bytes:
    import dataclasses

    from bench.experiment.reference import safe_compute

    return json.dumps(dataclasses.asdict(safe_compute(task, scenario))).encode()


def first_line(exc: BaseException) -> str:
    """The first line of an exception's text."""
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


# --------------------------------------------------------------------------- Dask


@contextlib.contextmanager
def dask_client(n_jobs: int, scheduler: str | None):
    """A Dask client: of the scheduler at ``scheduler``, else of a LocalCluster of ``n_jobs`` single-threaded workers."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UsageError("--backend dask needs dask.distributed: pip install 'tunebench[dist]'") from None
    with contextlib.ExitStack() as stack:
        stack.enter_context(
            quiet_loggers("distributed", "distributed.client")
        )  # a lost connection is our one line, not its tracebacks
        if scheduler:
            check_scheduler_address(scheduler)
            try:
                client = stack.enter_context(Client(scheduler, timeout="10s"))
            except (OSError, ValueError, TypeError) as exc:
                reason = shown_path(first_line(exc))  # distributed's text may name the address again
                raise UsageError(f"cannot reach the Dask scheduler at {shown_path(scheduler)}: {reason}") from None
        else:
            # no dashboard; the scheduler's own HTTP server on a free port, not on 8787 (perhaps another cluster's)
            with no_working_directory_imports(2) as safe_path:  # its nannies and workers start with python -c
                cluster = stack.enter_context(LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True,
                                                           host="127.0.0.1", dashboard_address=None,
                                                           scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                                           silence_logs=logging.ERROR))  # fmt: skip
            client = stack.enter_context(Client(cluster))
            # on every worker, a restarted one too: Ctrl-C is the run's, and plugins' own processes start as they would
            from bench.experiment.dask_setup import LocalWorkerSetup

            client.register_plugin(LocalWorkerSetup(safe_path))
        yield client


@contextlib.contextmanager
def quiet_loggers(*names: str):
    """Only CRITICAL records of the loggers ``names`` in the block."""
    loggers = [logging.getLogger(name) for name in names]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


BACKENDS = ("loky", "dask")


def check_backend(backend: str, scheduler: str | None) -> None:
    """A one-line UsageError for an unknown backend, a ``scheduler`` without the Dask backend or a malformed address.

    Cheap and import-free, so a run checks it before it parses the experiment or touches a folder.
    """
    if backend not in BACKENDS:
        raise UsageError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if scheduler is not None:
        if backend != "dask":
            raise UsageError("--scheduler goes with --backend dask")
        check_scheduler_address(scheduler)


def check_scheduler_address(address: str) -> None:
    """A one-line UsageError unless ``address`` is ``[tcp|tls|inproc|ucx]://HOST:PORT`` or ``HOST:PORT``."""
    scheme, sep, rest = address.rpartition("://")
    scheme = scheme if sep else "tcp"
    host, colon, port = rest.rpartition(":")
    if scheme not in ("tcp", "tls", "inproc", "ucx") or not host or not colon or not port.isdigit():
        raise UsageError(f"--scheduler {address!r}: expected tcp://HOST:PORT (a Dask scheduler's address)")


def run_dask(todo: list, exp, cases_dir: Path, client, progress: Callable[[], None]) -> None:
    """Run ``todo`` on Dask; this process stores each case as it arrives.

    One line (:class:`RunAborted`) when no worker has been connected for
    :data:`NO_WORKERS_TIMEOUT_S` or the scheduler is lost; the stored cases are
    kept either way. On Ctrl-C, the cases that had finished are stored first.
    """
    from distributed import wait
    from distributed.client import FutureCancelledError, FuturesCancelledError

    from bench.experiment.run_folder import save_case

    futures = {client.submit(supervised_case, case, exp, pure=False): case for case in todo}
    pending = set(futures)
    lost: list = []
    alone_since: float | None = None

    def collect(done) -> None:
        for fut in done:
            if fut.status == "finished":
                row, history = fut.result()
                save_case(cases_dir, futures[fut], row, history)
                progress()
            else:  # its worker died under it more than Dask allows (KilledWorker): not stored, --resume retries it
                lost.append(futures[fut])

    try:
        while pending:
            try:
                done, pending = wait(pending, timeout=DASK_POLL_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            except (FutureCancelledError, FuturesCancelledError, OSError):
                raise RunAborted("lost the connection to the Dask scheduler") from None
            collect(done)
            if done:
                alone_since = None
                continue
            if workers_connected(client):
                alone_since = None
            elif alone_since is None:
                alone_since = time.monotonic()
            elif time.monotonic() - alone_since > NO_WORKERS_TIMEOUT_S:
                what = "Dask worker" if client.status == "running" else "connection to the Dask scheduler"
                raise RunAborted(f"no {what} for {NO_WORKERS_TIMEOUT_S:g} s; {len(pending)} case(s) not run")
    except KeyboardInterrupt:
        with contextlib.suppress(Exception):
            collect([f for f in pending if f.status == "finished"])
        raise
    finally:
        with contextlib.suppress(Exception):
            client.cancel(list(pending), force=True)
    if lost:
        raise RunAborted(f"{len(lost)} case(s) lost their Dask worker repeatedly (KilledWorker); not stored")


def workers_connected(client) -> bool:
    """True when the client is connected and its scheduler has at least one worker."""
    if client.status != "running":
        return False
    try:
        return bool(client.nthreads())
    except Exception:  # noqa: BLE001 - an unreachable scheduler counts as no worker
        return False
