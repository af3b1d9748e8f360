"""The run folder: the marker that makes it one, the lock of its writer, and its stored cases.

A run folder is marked by ``tunebench-run.json``, written when the run starts;
it holds the format and the digest of the experiment its cases belong to.
``--force`` replaces only a marked folder, and deletes only the files a run
writes there (:data:`RUN_ENTRIES`; in ``stats/`` and ``figures/``, the files
the last report recorded writing in ``report-files.json``). The run that writes a folder (and
``tunebench report``) holds ``tunebench.lock``: an exclusive ``flock`` on a file
that names the writer's pid. The kernel drops the lock when its holder dies,
so the lock of a dead run is taken over, while a live writer makes a second
one refuse with one line.

Each finished case is data, never code: ``cases/<name>.json`` (its key, its
row; non-finite floats as ``NaN``/``Infinity``) and ``cases/<name>.npy`` (its
best-so-far history, read with ``allow_pickle=False``). A stored case that
does not parse, or whose key is not the one its name stands for, is moved to
``quarantine/``, named in one line on stderr, and run again.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import math
import os
import re
import shlex
import socket
import stat
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from bench.model import atomic
from bench.model.errors import OutputError, UsageError, shown_path

MARKER = "tunebench-run.json"
LOCK = "tunebench.lock"
REPORT_FILES = "report-files.json"
# the files a live report writes at names its record does not list, one line each (name, size, SHA-256) before the file
# takes its name, so that a report stopped before it records them leaves them the run's
REPORT_JOURNAL = "report-files.pending"
REPORT_FOLDERS = ("stats", "figures")
CASES_DIR = "cases"
QUARANTINE_DIR = "quarantine"
FORMAT = 1
# the columns without which a stored table is not one a run wrote
RUNS_COLUMNS = ("tuner", "plant", "objective", "seed", "scenario", "status", "cost", "budget")
HISTORY_COLUMNS = ("tuner", "plant", "objective", "seed", "scenario", "eval", "best")
# the text columns of a stored row; every other column is a number (or null), except the flags stable, on_boundary and feasible
STRING_COLUMNS = frozenset({"tuner", "plant", "objective", "scenario", "tuner_params", "controller", "status", "message",
                            "traceback", "tunebench_version", "code_fingerprint", "constraints", "active_constraints",
                            "constraint_values", "front", "zero_terms"})  # fmt: skip
# the integer columns of a stored row (int64 in the tables)
INTEGER_COLUMNS = frozenset({"seed", "budget", "n_evals"})
REPORT_OUTPUTS = ("summary.csv", "summary.tex", "report.md", "report.html")  # what a report writes at the top
# the tables a run writes at the top of its folder
RUN_TABLES = ("runs.parquet", "history.parquet", "references.parquet", "front.parquet")
# those that hold its cases' rows: running error cases again (--retry-errors) moves them to quarantine/
RETRIED_TABLES = ("runs.parquet", "history.parquet", "front.parquet")
# the entries of RUN_ENTRIES a run writes as folders; every other one it writes as a file
RUN_FOLDERS = frozenset({CASES_DIR, QUARANTINE_DIR, *REPORT_FOLDERS})
# what a run writes at the top of its folder: all that --force may delete
RUN_ENTRIES = frozenset({
    MARKER, LOCK, CASES_DIR, QUARANTINE_DIR, "config.toml", *RUN_TABLES, "timing.json", *REPORT_OUTPUTS, REPORT_FILES,
    REPORT_JOURNAL, *REPORT_FOLDERS,
})  # fmt: skip


# --------------------------------------------------------------------------- marker and lock


def write_marker(out: Path, experiment_digest: str, code=(), *, previous: str | None = None) -> None:
    """Mark ``out`` as a run folder of the experiment with this digest, whose cases the ``code`` fingerprints computed.

    ``previous``: the digest of the experiment the folder held before it grew;
    accepted until the grown ``config.toml`` is in place (see :func:`holds_experiment`).
    """
    marker = {"tunebench": "run folder", "format": FORMAT, "experiment_sha256": experiment_digest, "code": list(code)}
    if previous is not None:
        marker["previous_sha256"] = previous
    atomic.write_text(out / MARKER, json.dumps(marker))


def holds_experiment(marker: dict, digest: str) -> bool:
    """Whether the experiment with ``digest`` describes the folder's stored cases.

    A folder that was growing when it was interrupted holds the cases of the
    experiment before the growth, a subset of those after it: both describe them.
    """
    return digest in (marker["experiment_sha256"], marker.get("previous_sha256"))


def marker_code(marker: dict) -> list[str]:
    """The code fingerprints a marker names (none for a folder from before they were recorded)."""
    code = marker.get("code")
    return [c for c in code if isinstance(c, str)] if isinstance(code, list) else []


def read_marker(out: Path) -> dict:
    """The marker of a run folder; a folder without a readable one is a UsageError."""
    path = out / MARKER
    try:
        marker = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"{shown_path(out)} is not a tunebench run folder (no {MARKER})") from None
    except (OSError, ValueError) as exc:
        raise UsageError(f"{shown_path(path)}: unreadable run marker ({exc})") from None
    if not isinstance(marker, dict) or marker.get("format") != FORMAT or not isinstance(marker.get("experiment_sha256"), str):
        raise UsageError(f"{shown_path(path)}: not a run marker of this version of tunebench")
    return marker


_held_locks: set[int] = set()


def _release_in_child() -> None:
    """In a forked child, close the descriptors of the locks the parent holds: the ``flock`` belongs to the open file,
    which the child shares, so a child that outlives a killed writer would keep its folder locked."""
    for fd in _held_locks:
        with contextlib.suppress(OSError):
            os.close(fd)
    _held_locks.clear()


os.register_at_fork(after_in_child=_release_in_child)


@contextlib.contextmanager
def locked(out: Path, *, create: bool, reading: bool = False):
    """Hold the writer's lock of ``out`` (created first when ``create``) for the block.

    A folder another live process holds is a UsageError naming its pid; a path
    that cannot hold a run folder (a file, a read-only folder, a name too long)
    is an OutputError. ``reading`` (a merge's source, only read): on a folder of
    a read-only mount, where the lock cannot be created, a shared lock of the
    lock file it has (:func:`_shared_lock`).
    """
    out = Path(out)
    if create:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise OutputError(f"output path {shown_path(out)} exists and is not a folder") from None
        except OSError as exc:
            raise OutputError(f"cannot write to output folder {shown_path(out)}: {exc.strerror or exc}") from None
    elif not out.is_dir():
        raise UsageError(f"{shown_path(out)} is not a run folder (no such folder)")
    try:
        fd = _acquire(out / LOCK)
    except ReadOnlyFileSystem:
        if not reading:
            raise
        fd = None
    if fd is None:  # outside the handler: the block's own exceptions do not carry this one as their context
        with _shared_lock(out / LOCK):
            yield
        return
    _held_locks.add(fd)
    try:
        yield
    finally:
        with contextlib.suppress(OSError):  # under the lock: a waiting writer re-checks the inode it locked
            _unlink_if_still(out / LOCK, os.fstat(fd).st_ino)  # ours only, never a lock another writer put there
        _held_locks.discard(fd)
        os.close(fd)


LOCK_ATTEMPTS = 100  # of taking the lock while its file is replaced under us


class ReadOnlyFileSystem(OutputError):
    """The lock file cannot be created: the folder is on a read-only file system (or mount)."""


@contextlib.contextmanager
def _shared_lock(path: Path):
    """For a reader of a folder on a read-only mount: a shared lock on an existing lock file (a writer through
    another, writable mount of the folder holds it exclusively: a UsageError naming it), nothing without one."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:  # no lock file (no writer holds the folder), or one that is not a file: nothing to share
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            raise _written_by_another(path, fd) from None
        except OSError:  # a file system without flock: the folder is read as it is
            pass
        yield
    finally:
        os.close(fd)


def _acquire(path: Path) -> int:
    """An open, exclusively locked lock file at ``path`` that names this process."""
    for _ in range(LOCK_ATTEMPTS):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            if exc.errno in (errno.ELOOP, errno.EMLINK):  # a symlink at the lock's name (EMLINK: BSD): replaced
                _unlink_if_still(path, None)
                continue
            kind = ReadOnlyFileSystem if exc.errno == errno.EROFS else OutputError
            raise kind(f"cannot write to run folder {path.parent}: {exc.strerror or exc}") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise OutputError(f"cannot lock run folder {path.parent}: {path.name} is not a regular file")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            # a file system without flock: the pid in the file decides, a dead one's lock is taken over
            unsupported = exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS)
            if not unsupported or _holder_alive(fd):
                refused = _written_by_another(path, fd)
                os.close(fd)
                raise refused from None
        info = os.fstat(fd)
        try:
            same = info.st_ino == os.lstat(path).st_ino
            if same and info.st_nlink == 1:
                break
            if same:  # a hard link to a file elsewhere: writing would change it; under the lock, this name goes
                _unlink_if_still(path, info.st_ino)
        except FileNotFoundError:
            pass  # the previous holder removed the file we locked: lock the new one
        except OSError as exc:
            os.close(fd)
            raise OutputError(f"cannot lock run folder {path.parent}: {exc.strerror or exc}") from None
        except BaseException:  # _unlink_if_still's OutputError: the fd, flocked on a file elsewhere, does not leak
            os.close(fd)
            raise
        os.close(fd)
    else:
        raise OutputError(f"cannot lock run folder {path.parent}: {path.name} kept changing under {LOCK_ATTEMPTS} attempts")
    try:
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode())
    except OSError as exc:
        os.close(fd)
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    return fd


def _unlink_if_still(path: Path, inode: int | None) -> None:
    """Remove a link at the lock's name that the lock must not write through (what it points at stays), if it is
    still the one judged (a symlink for ``inode`` None, else that inode): not a lock file another contender has put
    there since."""
    try:
        found = os.lstat(path)
        if stat.S_ISLNK(found.st_mode) if inode is None else found.st_ino == inode:
            os.unlink(path)
    except FileNotFoundError:
        pass
    except OSError as exc:
        raise OutputError(f"cannot replace {path}: {exc.strerror or exc}") from None


def _lock_info(fd: int) -> tuple[int, str | None] | None:
    """The (pid, host) a lock file names, or None when it names none."""
    try:
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        return int(info["pid"]), info.get("host")
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _written_by_another(path: Path, fd: int) -> UsageError:
    """The refusal of a folder whose lock file ``path`` (open as ``fd``) another live writer holds, naming it."""
    return UsageError(f"{path.parent} is being written by another tunebench run ({_holder(fd)}); "
                      "wait for it to finish, or stop it first")  # fmt: skip


def _holder(fd: int) -> str:
    """Who holds a lock file, as its content says."""
    info = _lock_info(fd)
    return f"pid {info[0]} on {info[1] or '?'}" if info else "pid unknown"


def _holder_alive(fd: int) -> bool:
    """Whether the pid a lock file names is a live process (on another host: assumed live)."""
    info = _lock_info(fd)
    if info is None:
        return False
    if info[1] != socket.gethostname():
        return True
    try:
        os.kill(info[0], 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # alive, another user's
    return True


def entries(out: Path) -> list[Path]:
    """What ``out`` holds, besides a lock file; a path that is not a folder is an OutputError."""
    try:
        return sorted(p for p in out.iterdir() if p.name != LOCK)
    except FileNotFoundError:
        return []
    except NotADirectoryError:
        raise OutputError(f"output path {out} exists and is not a folder") from None
    except OSError as exc:
        raise OutputError(f"cannot read output folder {out}: {exc.strerror or exc}") from None


def unstarted(out: Path) -> bool:
    """Whether ``out`` holds only what a run stopped before its marker was in place leaves: an empty ``cases/``,
    perhaps with temporaries of the marker beside it (nothing of a user's, nothing computed: it is taken for an
    empty folder)."""
    found = entries(out)
    return bool(found) and all(
        (p.name == CASES_DIR and p.is_dir() and not p.is_symlink() and not any(p.iterdir()))
        or atomic.is_temporary(p, MARKER.__eq__)
        for p in found
    )


def clear(out: Path) -> None:
    """Delete a previous run from ``out`` for ``--force``: only a marked run folder, only what a run writes there."""
    import shutil

    if not (out / MARKER).is_file():
        raise UsageError(f"--force: {shown_path(out)} is not a tunebench run folder (no {MARKER}); nothing was deleted")
    foreign = [p for p in entries(out) if not _is_run_entry(p) and not _is_temporary(p, None)] + _foreign_inside(out)
    if foreign:
        journaled = str(foreign[0].relative_to(out)) in _journal_entries(out)
        why = (
            "which was changed or replaced after a report that was stopped wrote it"
            if journaled
            else "which a run does not write"
        )
        raise UsageError(f"--force: {shown_path(out)} holds {shown_entry(foreign[0], out)!r}, {why}; nothing was deleted")
    try:
        for path in entries(out):
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
    except OSError as exc:
        raise OutputError(f"--force: cannot delete {exc.filename or out}: {exc.strerror or exc}") from None


def _is_run_entry(path: Path) -> bool:
    """Whether the top-level entry ``path`` of a run folder has a name and a kind a run writes there: one of
    :data:`RUN_FOLDERS` a folder (or a link, of which --force removes the link), any other name of
    :data:`RUN_ENTRIES` no folder (a folder ``history.parquet/``, a partitioned Parquet dataset, is not the run's)."""
    if path.name not in RUN_ENTRIES:
        return False
    return path.is_symlink() or path.is_dir() == (path.name in RUN_FOLDERS)


def shown_entry(path: Path, out: Path) -> str:
    """An entry of run folder ``out`` as a message names it: relative to ``out``, a folder with a trailing ``/``."""
    name = str(path.relative_to(out))
    return f"{name}/" if path.is_dir() and not path.is_symlink() else name


# what a report of a version before report-files.json wrote in its folders (name patterns: the names a report gives
# its tables and figures); in a folder without that record a file of another name there is the user's
STATS_TABLES = ("fixed_budget", "fixed_budget_overall", "fixed_target", "ecdf", "ecdf_auc", "performance_ratios",
                "performance_profile", "references", "reference_gaps", "family_gains", "friedman", "mean_ranks", "pairs",
                "groups", "verdicts")  # fmt: skip
STUDY_TABLES = ("attainment", "eaf-difference", "knees")  # NAME-STUDY.csv
FIGURE_KINDS = ("step", "box", "cd", "fronts", "eaf-difference", "knee", "ecdf", "convergence", "profile")  # KIND-...
SLUG = r"[\w.=-]+"
RUN_FILES_INSIDE = {
    CASES_DIR: re.compile(r"[0-9a-f]{16}\.(json|npy)"),
    # a case's files and the run's tables a retried error case set aside, numbered when moved twice
    QUARANTINE_DIR: re.compile(rf"([0-9a-f]{{16}}\.(json|npy)|{'|'.join(re.escape(t) for t in RETRIED_TABLES)})(\.[0-9]+)?"),
    "stats": re.compile(rf"({'|'.join(STATS_TABLES)})\.csv|verdicts\.json|({'|'.join(STUDY_TABLES)})-{SLUG}\.csv"),
    "figures": re.compile(rf"(fuzzy-surfaces|({'|'.join(FIGURE_KINDS)})-{SLUG})\.(png|pdf|svg)"),
}


def _foreign_inside(out: Path) -> list[Path]:
    """Entries of the run's sub-folders that a run does not write (a sub-folder of them always counts).

    In ``stats/`` and ``figures/`` a run wrote what its last report recorded (:func:`recorded_report_files`);
    in a folder without that record, the files with a report's names (:func:`_earlier_report_files`); and what a
    report that was stopped wrote, by its journal (:func:`journaled_report_files`).
    """
    record = recorded_report_files(out)
    reported = _earlier_report_files(out) if record is None else record.written | record.earlier
    reported |= journaled_report_files(out)
    found = []
    for name, pattern in RUN_FILES_INSIDE.items():
        folder = out / name
        if folder.is_dir() and not folder.is_symlink():
            for p in sorted(folder.iterdir()):
                if name in REPORT_FOLDERS:
                    ours = p.is_file() and (f"{name}/{p.name}" in reported or _is_temporary(p, name))
                else:
                    ours = not p.is_dir() and (bool(pattern.fullmatch(p.name)) or _is_temporary(p, name))
                if not ours:
                    found.append(p)
    return found


# --------------------------------------------------------------------------- what a report wrote


class ReportFiles(NamedTuple):
    """The record of a report's files: those of ``stats/`` and ``figures/`` (names ``stats/NAME``, ``figures/NAME``)
    and its outputs at the top of the folder (:data:`REPORT_OUTPUTS`).

    ``written``: what the last report wrote; the next one removes those it does
    not write again. ``earlier``: files of a report's names found in a folder
    without a record, or top-level outputs beside a record that does not list
    them (both from a version before it): the run's for ``--force``, and never
    removed by a report.
    """

    written: frozenset[str]
    earlier: frozenset[str]


# a record's key saying it lists the report's top-level outputs too (an earlier version's lists only stats/, figures/)
WITH_OUTPUTS = "with_outputs"


def recorded_report_files(out: Path) -> ReportFiles | None:
    """The record of ``report-files.json``; None when no report recorded any (or a symlink is there, never followed).

    A record that does not parse, or names anything but a file of ``stats/`` and ``figures/`` and the top-level
    outputs, is a UsageError. The outputs beside a record of an earlier version, which did not list them, are its
    ``earlier`` files.
    """
    path = out / REPORT_FILES
    again = f"`tunebench report {shlex.quote(str(out))}` writes it again"
    try:
        with os.fdopen(_open_regular(out, REPORT_FILES), "rb") as fh:
            record = json.loads(fh.read())
    except FileNotFoundError:
        return None
    except UsageError:
        raise
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.EMLINK):  # a symlink there: no report's record, and replaced by the next
            return None
        raise UsageError(f"{shown_path(path)}: unreadable record of a report's files ({exc}); {again}") from None
    except ValueError as exc:
        raise UsageError(f"{shown_path(path)}: unreadable record of a report's files ({exc}); {again}") from None
    lists = [record.get(k) for k in ReportFiles._fields] if isinstance(record, dict) and record.get("format") == FORMAT else []
    if not lists or not all(isinstance(names, list) and all(map(_report_name, names)) for names in lists):
        raise UsageError(f"{shown_path(path)}: not a record of a report's files of this version (lists of stats/NAME, "
                         f"figures/NAME and {', '.join(REPORT_OUTPUTS)}); {again}")  # fmt: skip
    files = ReportFiles(*(frozenset(names) for names in lists if isinstance(names, list)))
    if record.get(WITH_OUTPUTS) is not True:
        files = files._replace(earlier=files.earlier | {name for name in REPORT_OUTPUTS if _regular(out / name)})
    return files


def _report_file_name(name) -> bool:
    """Whether ``name`` is one of a file of ``stats/`` or ``figures/`` (``stats/NAME``, ``figures/NAME``)."""
    sub, _, file = name.partition("/") if isinstance(name, str) else ("", "", "")
    return sub in REPORT_FOLDERS and file not in ("", ".", "..") and "/" not in file


def _report_name(name) -> bool:
    """Whether ``name`` is one a report's record and journal give: of a file of ``stats/`` or ``figures/``, or one of
    :data:`REPORT_OUTPUTS`."""
    return _report_file_name(name) or name in REPORT_OUTPUTS


def record_report_files(out: Path, files: ReportFiles) -> None:
    """Write ``report-files.json``: what ``--force`` may delete in ``stats/`` and ``figures/``, and which files a
    report may write over."""
    record = {"format": FORMAT, WITH_OUTPUTS: True, **{k: sorted(v) for k, v in files._asdict().items()}}
    atomic.write_text(out / REPORT_FILES, json.dumps(record, indent=1) + "\n")


@contextlib.contextmanager
def recorded_report(out: Path):
    """Record in ``report-files.json`` the files that a report writes in the block (:class:`ReportFiles`).

    The block's own writes are collected (:func:`bench.model.atomic.recording`); it adds those of other processes
    to the set this yields. When the block ends normally, what the previous record listed as written and the block
    did not write again is removed (it would contradict the new report). When it raises, the record keeps the
    previous files and adds the new ones, and that exception is the one that propagates. Without a record (a
    folder of an earlier version) the files of a report's names are kept as ``earlier``; a damaged record is
    replaced, and no file the block does not write is the run's.

    A file of ``stats/`` or ``figures/`` that the record does not list (without a record or with a damaged one:
    that has no report's name), and in a folder that is not a run folder a top-level output it does not list, is the
    user's, whether it was there before the block or put there while it runs: a write over it in the block is
    refused with a UsageError, as ``--force`` refuses to delete it. So that a report killed before it records its
    files does not leave them looking like the user's, each file of a name the record does not list is appended to
    ``report-files.pending`` with its size and SHA-256 once it is complete, before it takes that name; the next
    report takes as the run's the files whose content the journal gives their names (:func:`journaled_report_files`),
    and the record replaces the journal.
    """
    try:
        record = recorded_report_files(out)
        if record is None:
            record = ReportFiles(frozenset(), _earlier_report_files(out))
        reports = record.written | record.earlier
    except UsageError:
        record = ReportFiles(frozenset(), frozenset())
        reports = _earlier_report_files(out)
    if (out / REPORT_JOURNAL).is_symlink():
        atomic.remove(out / REPORT_JOURNAL)  # not a journal a report wrote: it is appended to, never followed
    stopped = journaled_report_files(out)
    record = record._replace(written=record.written | stopped)
    # a run folder's top-level outputs are the run's by its marker; journaled all the same until the record lists
    # them, so that a copy of the folder without its marker keeps them the report's
    runs = frozenset(REPORT_OUTPUTS) if (out / MARKER).is_file() else frozenset()
    guard = _ReportWrites(out, recorded=reports, written=_journal_entries(out), runs=runs)
    elsewhere: set[Path] = set()
    done = False
    with atomic.recording() as here, atomic.guarding(guard.check, guard.placing):
        try:
            yield elsewhere
            done = True
        finally:
            written = _report_names(out, here | elsewhere)
            # a worker interrupted or killed mid-figure reports none of its files: the journal still names them
            begun = journaled_report_files(out)
            both = ReportFiles(record.written | written | begun, record.earlier)  # first: a stop before the removals loses none
            try:
                record_report_files(out, both)
                atomic.remove(out / REPORT_JOURNAL)  # the record names all it did
            except OutputError:
                if done:
                    raise  # else the block's own exception is the one to name
            if done:
                atomic.remove(*(out / name for name in sorted(record.written - written)))
                earlier = frozenset(name for name in record.earlier - written if (out / name).is_file())
                record_report_files(out, ReportFiles(written, earlier))


class _ReportWrites:
    """The checks :func:`recorded_report` makes around each file it writes (:func:`bench.model.atomic.guarding`).

    ``recorded``: the names of a report's files (:func:`_report_name`) that are the run's by its record (or, without
    one, by an earlier version's names); ``written``: the contents (:func:`_content`) that reports gave the files of
    other names, by the journal; ``runs``: names that are the run's whatever their content (a run folder's top-level
    outputs). A write over a file there whose name is none of these and whose content is none of its name's (one
    the user put there or changed, before the report or while it runs) is a UsageError. Each finished file of a name
    not recorded is journaled with its content just before it takes its name.
    """

    def __init__(self, out: Path, *, recorded: frozenset[str], written: dict[str, set[tuple[int, str]]],
                 runs: frozenset[str] = frozenset()) -> None:  # fmt: skip
        self.out, self.recorded, self.runs = out, recorded, runs
        self.written = {name: set(ids) for name, ids in written.items()}

    def check(self, path: Path) -> None:
        """Refuse a write over a file of ``path``'s name that is not a report's."""
        for name in _report_names(self.out, [path]) - self.recorded - self.runs:
            if path.is_file() and not path.is_symlink() and not _holds(path, self.written.get(name, ())):
                why = (f"which was changed or replaced after a report of {self.out} that was stopped wrote it"
                       if name in self.written else f"which no report of {self.out} wrote")  # fmt: skip
                raise UsageError(f"{shown_path(path)}: a report would write over this file, {why} ({REPORT_FILES} does not list "
                                 f"it); move it, then run `tunebench report {shlex.quote(str(self.out))}`")  # fmt: skip

    def placing(self, path: Path, temporary: Path) -> None:
        """Check ``path`` again (a file may have been put there while this one was drawn), then journal the finished
        ``temporary`` that is about to be renamed to it."""
        self.check(path)
        names = _report_names(self.out, [path]) - self.recorded
        if names:
            content = _content(temporary)
            for name in names:
                _journal(self.out / REPORT_JOURNAL, name, content)
                self.written.setdefault(name, set()).add(content)


def _journal(path: Path, name: str, content: tuple[int, str]) -> None:
    """Append the line ``name<TAB>size<TAB>sha256`` of a file's ``content`` to ``path``, on disk before that file takes
    the name (a symlink at ``path`` is not followed)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o666)
        try:
            # one short O_APPEND write: lines of concurrent writers do not mix
            os.write(fd, f"{name}\t{content[0]}\t{content[1]}\n".encode())
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None


def journaled_report_files(out: Path) -> frozenset[str]:
    """The files (named as :func:`_report_name` says) that ``report-files.pending`` shows a report wrote before it
    was stopped.

    A file counts while its content is one the journal gives its name (a copy of the folder, a move or a ``touch``
    keep it the report's): not when the report was stopped before the file took the name, and not once a file of the
    user's is there or the file was changed (:func:`_disowned_report_files`). Lines that are not a journal's line of
    a report's file are ignored, and so is a symlink at the journal's name.
    """
    return frozenset(name for name, ids in _journal_entries(out).items() if _holds(out / name, ids))


def _disowned_report_files(out: Path) -> frozenset[str]:
    """The files at names the journal gives, with a content it does not give them: put there, or changed, after the
    report that wrote at those names stopped."""
    return frozenset(name for name, ids in _journal_entries(out).items() if _regular(out / name) and not _holds(out / name, ids))


def _journal_entries(out: Path) -> dict[str, set[tuple[int, str]]]:
    """The contents (size, sha256) the journal gives each name of a report's file (:func:`_report_name`)."""
    entries: dict[str, set[tuple[int, str]]] = {}
    for line in _journal_lines(out) or ():
        parsed = _journal_line(line)
        if parsed is not None and _report_name(parsed[0]):
            entries.setdefault(parsed[0], set()).add(parsed[1])
    return entries


def _journal_lines(out: Path) -> list[str] | None:
    """The lines of ``report-files.pending``; None when there is none (or a symlink is there). Anything but a regular
    file there (a folder, a pipe) is a UsageError."""
    try:
        fd = _open_regular(out, REPORT_JOURNAL)
    except OSError:
        return None
    with os.fdopen(fd, "rb") as fh:
        return fh.read().decode("utf-8", errors="replace").splitlines()


# what a report keeps in each file of its own bookkeeping
REPORT_KEEPS = {REPORT_FILES: "the record of the files it wrote", REPORT_JOURNAL: "the journal of the files it writes"}


def _open_regular(out: Path, name: str) -> int:
    """A descriptor to read the file ``out / name`` (one of :data:`REPORT_KEEPS`), opened without following a symlink
    or waiting on a pipe; a UsageError when something else is there (a folder, a pipe), an OSError as ``os.open``
    raises it (ELOOP for a symlink)."""
    fd = os.open(out / name, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW)
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise _not_a_file(out, name)
    return fd


def _not_a_file(out: Path, name: str) -> UsageError:
    return UsageError(f"{out / name}: not a file, where a report keeps {REPORT_KEEPS[name]}; move it, then run "
                      f"`tunebench report {shlex.quote(str(out))}`")  # fmt: skip


def _check_report_keeps_files(out: Path) -> None:
    """A UsageError when a folder or a pipe is at a name of :data:`REPORT_KEEPS` (a symlink is replaced, not read)."""
    for name in REPORT_KEEPS:
        with contextlib.suppress(FileNotFoundError):
            mode = os.lstat(out / name).st_mode
            if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
                raise _not_a_file(out, name)


JOURNAL_LINE = re.compile(r"(?P<name>[^\t]+)\t(?P<size>[0-9]{1,20})\t(?P<sha256>[0-9a-f]{64})")


def _journal_line(line: str) -> tuple[str, tuple[int, str]] | None:
    """``(name, (size, sha256))`` of a journal's line; None for any other text."""
    match = JOURNAL_LINE.fullmatch(line)
    return None if match is None else (match["name"], (int(match["size"]), match["sha256"]))


def _content(path: Path) -> tuple[int, str]:
    """The size and SHA-256 (hex) of the file ``path``."""
    import hashlib

    with open(path, "rb") as fh:
        digest = hashlib.file_digest(fh, "sha256").hexdigest()
        return fh.tell(), digest


def _regular(path: Path) -> bool:
    return path.is_file() and not path.is_symlink()


def _holds(path: Path, contents) -> bool:
    """Whether the regular file ``path`` has one of ``contents`` (size first: most files are read only when it
    matches)."""
    if not contents or not _regular(path):
        return False
    try:
        size = path.stat().st_size
        return any(size == s for s, _ in contents) and _content(path) in contents
    except OSError:
        return False


def _report_folder_files(out: Path) -> frozenset[str]:
    """The regular files (not symlinks) of ``stats/`` and ``figures/``, named as a record names them."""
    return frozenset(f"{sub}/{p.name}" for sub in REPORT_FOLDERS if (out / sub).is_dir() and not (out / sub).is_symlink()
                     for p in (out / sub).iterdir() if p.is_file() and not p.is_symlink())  # fmt: skip


def check_report_may_write(out: Path) -> None:
    """A UsageError when ``out`` is no run folder and holds a file a report would write over that no report recorded.

    In a run folder (its marker) those names are the run's; elsewhere (tables copied into a folder of one's own)
    a report writes over nothing it did not write itself: not a ``report-files.json`` that is no report's record, nor
    a ``report-files.pending`` that is no report's journal (an empty one either), nor a top-level output its record
    does not list. A symlink at a name does not count: it is replaced, and its target left alone. In either kind
    of folder, a folder or a pipe at the name of the journal or the record is a UsageError.
    """
    _check_report_keeps_files(out)  # before the report starts, not when it records what it wrote
    if (out / MARKER).is_file():
        return
    record = None
    if (out / REPORT_FILES).exists() and not (out / REPORT_FILES).is_symlink():
        with contextlib.suppress(UsageError):
            record = recorded_report_files(out)  # a report wrote here before: the record says which files are its own
        if record is None:
            raise UsageError(f"{shown_path(out)} is not a tunebench run folder (no {MARKER}) and its {REPORT_FILES} is not a record "
                             "a report wrote, which a report would write over; move it, or report a copy of the tables "
                             "in a new folder")  # fmt: skip
    lines = _journal_lines(out)
    if lines is not None and (not lines or any(_journal_line(line) is None for line in lines)):
        raise UsageError(f"{shown_path(out)} is not a tunebench run folder (no {MARKER}) and its {REPORT_JOURNAL} is not a journal a "
                         "report wrote, which a report would append to and delete; move it, or report a copy of the "
                         "tables in a new folder")  # fmt: skip
    ours = journaled_report_files(out)  # a report that was stopped: what it had begun is its own
    if record is not None:
        ours |= record.written | record.earlier
    held = [name for name in REPORT_OUTPUTS if _regular(out / name) and name not in ours]
    # without a record, files of a report's names in stats/ and figures/ are the user's too
    held += sorted(((_earlier_report_files(out) if record is None else frozenset()) | _disowned_report_files(out)) - ours)
    if held:
        raise UsageError(f"{shown_path(out)} is not a tunebench run folder (no {MARKER}) and holds {held[0]!r}, which a report "
                         "would write over; move it, or report a copy of the tables in a new folder")  # fmt: skip


def _report_names(out: Path, paths) -> frozenset[str]:
    """The names (:func:`_report_name`) of those of ``paths`` that are a report's files of ``out``: of its report
    folders, or its top-level outputs."""
    paths = [Path(p) for p in paths]
    return frozenset([f"{p.parent.name}/{p.name}" for p in paths
                      if p.parent.name in REPORT_FOLDERS and p.parent == out / p.parent.name]
                     + [p.name for p in paths if p.parent == out and p.name in REPORT_OUTPUTS])  # fmt: skip


def _earlier_report_files(out: Path) -> frozenset[str]:
    """The files of ``stats/`` and ``figures/`` with a report's names (:data:`RUN_FILES_INSIDE`): in a folder without
    a record, what a report of an earlier version wrote; not those at names the journal gives, which are a report's of
    this version only by their content (:func:`journaled_report_files`)."""
    named = frozenset(
        name for name in _report_folder_files(out) if RUN_FILES_INSIDE[(parts := name.split("/"))[0]].fullmatch(parts[1])
    )
    return named - _journal_entries(out).keys()


def _writes(sub: str | None, *, run: bool = True):
    """Whether a run writes a file of a name at the top of its folder (``sub`` None) or in sub-folder ``sub``: the
    names its interrupted writes leave temporaries of. A run folder's report sub-folders hold files of names of every
    kind; in a folder that is not a run folder (``run`` False) a report writes only its own names there."""
    if sub is None:
        return RUN_ENTRIES.__contains__ if run else frozenset({*REPORT_OUTPUTS, REPORT_FILES}).__contains__
    return (lambda name: True) if run and sub in REPORT_FOLDERS else RUN_FILES_INSIDE[sub].fullmatch


def _is_temporary(path: Path, sub: str | None) -> bool:
    """Whether ``path``, at the top of a run folder or in its sub-folder ``sub``, is a temporary the run left."""
    return atomic.is_temporary(path, _writes(sub))


def remove_temporaries(out: Path, *, run: bool = True) -> None:
    """Delete what interrupted writes left behind (only under the lock: no other writer is live); in a folder that is
    not a run folder (``run`` False), only the temporaries of a report's own names."""
    stale = atomic.temporaries(out, _writes(None, run=run))
    for sub in (CASES_DIR, *REPORT_FOLDERS) if run else REPORT_FOLDERS:
        if (out / sub).is_dir() and not (out / sub).is_symlink():
            stale += atomic.temporaries(out / sub, _writes(sub, run=run))
    for path in stale:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


# --------------------------------------------------------------------------- cases


def save_case(cases_dir: Path, case, row: dict, history: np.ndarray) -> None:
    """Store one finished case: its history, then its key and row (the row's file is the commit)."""
    history = np.asarray(history, dtype=float)
    stem = Path(case.file_name).stem
    # not flushed to disk: after a power cut a lost history fails load_case's length check and the case re-runs
    atomic.save_npy(cases_dir / f"{stem}.npy", history, durable=False)
    record = {"format": FORMAT, "key": case.key, "history_len": len(history), "row": row}
    atomic.write_text(cases_dir / case.file_name, json.dumps(record, default=_plain))


STATUSES = ("ok", "error", "not-applicable")


def row_problem(row: dict, expect: dict | None) -> str | None:
    """What is wrong with a stored row (wrong types, an unknown status, a cost that is not its metric's), or None.

    ``expect`` holds the values the experiment fixes for every row (``budget``, ``scenario``), and ``robust``:
    whether the run has a robust cost. A row's cost is its objective's metric, or in a run with a robust cost its
    ``robust_cost`` (a row of such a run without one has no controller, and an infinite cost).
    """
    for column, value in row.items():
        if column in STRING_COLUMNS:
            if not isinstance(value, str):
                return f"its {column!r} is not text"
        elif column in ("stable", "on_boundary", "feasible"):
            if not isinstance(value, bool):
                return f"its {column!r} is not true or false"
        elif column in INTEGER_COLUMNS:
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**63:
                return f"its {column!r} is not a count (an integer in [0, 2**63))"
        elif value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
            return f"its {column!r} is not a number"
        elif isinstance(value, int) and not -(2**63) <= value < 2**63:  # the runs table could not hold it
            return f"its {column!r} is an integer outside the signed 64-bit range"
    if row["status"] not in STATUSES:
        return f"its status {row['status']!r} is none of {', '.join(STATUSES)}"
    if math.isnan(row["cost"]) or row["cost"] < 0:
        return f"its cost {row['cost']!r} is not a cost"
    metric = str(row.get("objective", "")).upper()
    robust = (expect or {}).get("robust")
    if row.get("robust_cost") is not None:
        if robust is False:
            return "it has a robust cost, and the experiment has none"
        if row["robust_cost"] != row["cost"]:
            return f"its cost {row['cost']!r} is not its robust cost {row['robust_cost']!r}"
    elif robust and metric in row and math.isfinite(row["cost"]):
        return f"its cost {row['cost']!r} is not a robust cost, which the experiment has"
    elif metric in row and row[metric] != row["cost"]:
        return f"its cost {row['cost']!r} is not its {metric} {row[metric]!r}"
    for column, value in (expect or {}).items():
        if column != "robust" and row.get(column) != value:
            return f"its {column} is {row.get(column)!r}, the experiment's {value!r}"
    return None


def read_case(cases_dir: Path, case, expect: dict | None = None) -> tuple[dict, np.ndarray] | None:
    """The stored result of a case, None when it is not stored; a ValueError naming the file when it is unusable.

    Never changes the folder (a merge reads its sources with it).
    """
    from bench.experiment.runner import row_columns

    path = cases_dir / case.file_name
    npy = path.with_suffix(".npy")
    if not path.exists() and not path.is_symlink():
        return None
    reading = path
    try:
        if path.is_symlink() or npy.is_symlink():
            raise ValueError("a symlink, not a stored case")
        record = json.loads(path.read_bytes())
        if not isinstance(record, dict) or record.get("format") != FORMAT or not isinstance(record.get("row"), dict):
            raise ValueError("not a stored case of this version of tunebench")
        key, row = record.get("key"), record["row"]
        if key != case.key or any(row.get(k) != v for k, v in key.items()):
            raise ValueError(f"holds the case {key!r}, not the one its name stands for")
        missing = sorted(row_columns() - row.keys())  # every column the report reads: a row of older code may lack one
        if missing:
            raise ValueError(f"its row lacks {missing[0]!r}" + (f" and {len(missing) - 1} more" if len(missing) > 1 else ""))
        problem = row_problem(row, expect)
        if problem:
            raise ValueError(problem)
        reading = npy
        with open(npy, "rb") as fh:
            # the header first: a header that claims a vast shape would have np.load allocate it
            shape, dtype = npy_header(fh)
            if dtype != np.float64 or shape != (record.get("history_len"),):
                raise ValueError(f"{npy.name} is not the case's history")
            fh.seek(0)
            history = np.load(fh, allow_pickle=False)
    except (OSError, EOFError, ValueError, TypeError, RecursionError, MemoryError) as exc:
        raise UnusableCase(reading, f"{type(exc).__name__}: {exc}") from None
    return row, history


def npy_header(fh) -> tuple[tuple, np.dtype]:
    """The shape and dtype an ``.npy`` file open at its start declares (versions 1 and 2, which ``np.save`` writes
    for numbers); a ValueError for any other file."""
    version = np.lib.format.read_magic(fh)
    if version not in ((1, 0), (2, 0)):
        raise ValueError(f"an .npy file of version {version}")
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, _, dtype = read(fh)
    return shape, dtype


class UnusableCase(ValueError):
    """A stored case file that cannot be trusted: ``path`` is the culprit, ``reason`` says why."""

    def __init__(self, path: Path, reason: str):
        super().__init__(f"{path}: unusable ({' '.join(reason.split())[:200]})")
        self.path, self.reason = path, reason


def load_case(cases_dir: Path, case, expect: dict | None = None) -> tuple[dict, np.ndarray] | None:
    """The stored result of a case; None when it has not finished or its files were quarantined.

    A row that :func:`row_problem` finds wrong (with ``expect``, the values the
    experiment fixes) is quarantined like a file that does not parse.
    """
    try:
        return read_case(cases_dir, case, expect)
    except UnusableCase as exc:
        path = cases_dir / case.file_name
        quarantine(cases_dir.parent, exc.path, [path, path.with_suffix(".npy")], exc.reason)
        return None


def quarantine(out: Path, culprit: Path, paths: list[Path], reason: str) -> None:
    """Move stored files that cannot be trusted to ``out/quarantine/``; one line on stderr names ``culprit``."""
    target, moved = set_aside(out, paths)
    reason = " ".join(reason.split())[:200]
    print(f"tunebench: {culprit}: unusable ({reason}); moved {', '.join(moved)} to {target}, the case runs again",
          file=sys.stderr)  # fmt: skip


def set_aside(out: Path, paths: list[Path]) -> tuple[Path, list[str]]:
    """Move the existing ``paths`` to ``out/quarantine/``, never over a file there (``NAME.1``, ...); the folder and
    the names moved."""
    target = atomic.folder(out / QUARANTINE_DIR)
    moved = []
    for path in paths:
        if not path.exists() and not path.is_symlink():
            continue
        dest = target / path.name
        n = 0
        while dest.exists() or dest.is_symlink():
            n += 1
            dest = target / f"{path.name}.{n}"
        try:
            os.replace(path, dest)
        except OSError as exc:
            raise OutputError(f"cannot move {path} to {target}: {exc.strerror or exc}") from None
        moved.append(path.name)
    return target, moved


def _plain(obj):
    """``json.dumps`` fallback: numpy scalars as Python numbers."""
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not stored in a case row")


# --------------------------------------------------------------------------- stored tables


# the numeric columns of the stored tables and the dtype test each must pass
COLUMN_KINDS = {**dict.fromkeys([*INTEGER_COLUMNS, "eval"], pd.api.types.is_integer_dtype),
                **dict.fromkeys(["cost", "best"], pd.api.types.is_float_dtype)}  # fmt: skip


def read_table(path: Path, columns) -> pd.DataFrame:
    """A stored Parquet table; a missing, unreadable or foreign file is one UsageError naming it."""
    if not path.is_file():
        raise UsageError(f"{shown_path(path)}: missing")
    try:
        table = pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds for a damaged file
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UsageError(f"{shown_path(path)}: unreadable ({first})") from None
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise UsageError(f"{shown_path(path)}: not a tunebench table (no column {missing[0]!r})")
    for column, kind in COLUMN_KINDS.items():
        if column in table and not kind(table[column].dtype):
            what = "integers" if kind is pd.api.types.is_integer_dtype else "numbers"
            raise UsageError(
                f"{shown_path(path)}: not a tunebench table (column {column!r} holds {table[column].dtype}, not {what})"
            )
    key = [c for c in ("tuner", "plant", "objective", "seed", "eval") if c in columns]
    if "controller" in table:  # a tuner's cases on several controller families
        key.append("controller")
    if table.duplicated(subset=key).any():
        raise UsageError(f"{shown_path(path)}: not a tunebench table (a row stands twice under the same key)")
    return table
