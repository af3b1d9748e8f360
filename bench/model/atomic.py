"""Write a file whole or not at all, and never through a symlink.

Every output of a run folder goes through these helpers: the content is written
to a temporary file in the same folder, flushed to disk, then renamed over the
name. A reader never sees half a file, an interrupted write leaves the old file
(or nothing) plus a temporary that the next run removes, and a symlink at the
name is replaced by the new file instead of having its target overwritten.
An OS error (a read-only folder, a full disk, a name too long) is an
:class:`~bench.model.errors.OutputError` naming the file. Inside
:func:`recording`, every file written is collected (a report records what it
wrote this way); inside :func:`guarding`, a check may refuse a write before it
starts (a report refuses to write over a file no report wrote), and a second
one may read the finished file just before it takes its name.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

from bench.model.errors import OutputError

TMP_SUFFIX = ".tmp"
# a temporary's name: mkstemp's ".NAME." prefix, its 8 random characters, the suffix
TEMPORARY_NAME = re.compile(r"\.(?P<target>.+)\.[a-z0-9_]{8}" + re.escape(TMP_SUFFIX))
# files are created by mkstemp as 0600; give them the mode open() would (0666 less the umask)
_UMASK = os.umask(0)
os.umask(_UMASK)


_recorders: list[set[Path]] = []
# a forked child records for itself: its writes never reach the parent's sets
os.register_at_fork(after_in_child=_recorders.clear)
# (check, placing) pairs called around each write; a forked child keeps them (a report's figure workers refuse what
# it refuses)
_guards: list[tuple[Callable[[Path], None], Callable[[Path, Path], None] | None]] = []


@contextlib.contextmanager
def recording():
    """Collect, in the set this yields, the path of every file these helpers write in this process during the block."""
    written: set[Path] = set()
    _recorders.append(written)
    try:
        yield written
    finally:
        del _recorders[next(i for i, r in enumerate(_recorders) if r is written)]  # this set, not an equal one


@contextlib.contextmanager
def guarding(check: Callable[[Path], None], placing: Callable[[Path, Path], None] | None = None):
    """Call ``check(path)`` before every file these helpers write in this process (and in its forks) during the block;
    an exception it raises refuses the write, and nothing of that file is written.

    ``placing(path, temporary)``, when given, is called once the file is complete, with the temporary that is about
    to be renamed to ``path``; an exception it raises refuses the write too.
    """
    guard = (check, placing)
    _guards.append(guard)
    try:
        yield
    finally:
        del _guards[next(i for i, g in enumerate(_guards) if g is guard)]


def temporary_target(name: str) -> str | None:
    """The name of the file whose write left a temporary named ``name``; None for a name no temporary has."""
    match = TEMPORARY_NAME.fullmatch(name)
    return match["target"] if match else None


def is_temporary(path: Path, ours: Callable[[str], bool] = lambda target: True) -> bool:
    """Whether ``path`` is a temporary these helpers leave when a write is interrupted, of a file ``ours`` accepts the
    name of: a regular file of a temporary's name (a user's ``.notes.tmp`` has none, and a folder is never one)."""
    target = temporary_target(path.name)
    return target is not None and bool(ours(target)) and path.is_file() and not path.is_symlink()


def temporaries(folder: Path, ours: Callable[[str], bool] = lambda target: True) -> list[Path]:
    """The temporaries (:func:`is_temporary`) in ``folder``."""
    return sorted(p for p in folder.glob(f".*{TMP_SUFFIX}") if is_temporary(p, ours))


def replace(path: Path, write: Callable, *, text: bool = False, durable: bool = True) -> Path:
    """Call ``write(fh)`` on a temporary file next to ``path``, then rename it over ``path``.

    ``durable``: flush the content to disk before the rename (skip it only for a
    file whose loss a later, durable file detects).
    """
    path = Path(path)
    for check, _ in _guards:
        check(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "w" if text else "wb", encoding="utf-8" if text else None) as fh:
            write(fh)
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        for _, placing in _guards:
            if placing is not None:
                placing(path, Path(tmp))
        os.replace(tmp, path)
        for written in _recorders:
            written.add(path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
    return path


def write_text(path: Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return replace(path, lambda fh: fh.write(text), text=True)


def write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return replace(path, lambda fh: fh.write(data))


def to_parquet(frame, path: Path, **kwargs) -> Path:
    """``frame.to_parquet(path, **kwargs)``, atomically."""
    return replace(path, lambda fh: frame.to_parquet(fh, **kwargs))


def to_csv(frame, path: Path, **kwargs) -> Path:
    """``frame.to_csv(path, **kwargs)``, atomically."""
    return replace(path, lambda fh: frame.to_csv(fh, **kwargs), text=True)


def savefig(fig, path: Path, **kwargs) -> Path:
    """``fig.savefig(path, **kwargs)``, atomically (the format follows the suffix)."""
    return replace(path, lambda fh: fig.savefig(fh, format=Path(path).suffix.lstrip(".") or None, **kwargs))


def save_npy(path: Path, array, *, durable: bool = True) -> Path:
    """``numpy.save`` without pickles, atomically."""
    import numpy as np

    return replace(path, lambda fh: np.save(fh, np.asarray(array), allow_pickle=False), durable=durable)


def remove(*paths: Path) -> None:
    """Delete each of ``paths`` that is a file or a symlink (never what a link points to); a missing one is fine."""
    for path in paths:
        if Path(path).is_symlink() or Path(path).is_file():
            Path(path).unlink()


def folder(path: Path) -> Path:
    """``path`` as a real folder: created if missing; a symlink there is removed first, never followed."""
    path = Path(path)
    try:
        if path.is_symlink():
            path.unlink()
        path.mkdir(exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create folder {path}: {exc.strerror or exc}") from None
    if not path.is_dir():
        raise OutputError(f"cannot create folder {path}: a file of that name is in the way")
    return path
