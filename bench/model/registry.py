"""One registry for built-in and third-party plugins, fed by entry points.

Groups ``tunebench.plants`` and ``tunebench.tuners``. Built-ins are declared in
this project's own ``pyproject.toml`` exactly like a third-party plugin would
declare them, so there is a single discovery path. Names come from the
entry-point metadata alone; a plugin's module is imported only when that
plugin is used (so a plugin that is slow, broken or blocking at import affects
only the commands that use it). A third-party name that clashes with a
built-in, or with an earlier plugin, is a :class:`~bench.model.errors.PluginWarning`
naming both sources, and the built-in (or the first) wins. A plugin that fails
to import, or that is not a Plant or Tuner subclass, is skipped with a warning.
"""

from __future__ import annotations

import contextlib
import difflib
import functools
import inspect
import signal
import threading
import warnings
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from bench.model.errors import PluginWarning, UsageError, shown

GROUPS = {"plant": "tunebench.plants", "tuner": "tunebench.tuners"}
# the distribution whose entry points are the built-ins
BUILTIN = "tunebench"
# a plugin module still importing after this long is skipped (it would otherwise hang the command using it)
IMPORT_TIMEOUT_S = 30.0


class RegistryError(UsageError):
    """A registered object is not usable as the plugin it claims to be."""


def _distribution(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return dist.metadata["Name"] if dist is not None else "?"


@functools.cache
def _entry_points(kind: str) -> dict[str, EntryPoint]:
    """name -> entry point, from metadata only (nothing imported); clashes resolved with a warning."""
    found: dict[str, EntryPoint] = {}
    for ep in sorted(entry_points(group=GROUPS[kind]), key=lambda e: _distribution(e) != BUILTIN):
        if ep.name not in found:
            found[ep.name] = ep
            continue
        kept = found[ep.name]
        if kept.value == ep.value:  # the same distribution seen twice on sys.path
            continue
        winner = "the built-in" if _distribution(kept) == BUILTIN else "the first"
        warnings.warn(f"two {kind}s are named {ep.name!r}: {kept.value} ({_distribution(kept)}) and {ep.value} "
                      f"({_distribution(ep)}); using {winner}, {kept.value}", PluginWarning, stacklevel=3)  # fmt: skip
    return dict(sorted(found.items()))


@functools.cache
def _load(kind: str, name: str) -> Any:
    """The class behind entry point ``name``, or a RegistryError saying why it cannot be used."""
    from bench.model.contracts import Plant, Tuner

    ep = _entry_points(kind)[name]
    try:
        with time_limit(IMPORT_TIMEOUT_S, f"did not finish importing within {IMPORT_TIMEOUT_S:g} s"):
            obj = ep.load()
    except Exception as exc:  # noqa: BLE001 - any import failure of a plugin is reported, not raised
        raise RegistryError(f"{kind} plugin {name!r} ({ep.value}) failed to import: {type(exc).__name__}: {exc}") from None
    base: type[Plant] | type[Tuner] = Plant if kind == "plant" else Tuner
    if not (inspect.isclass(obj) and issubclass(obj, base)):
        raise RegistryError(f"{kind} plugin {name!r} ({ep.value}) is not a {base.__name__} subclass")
    if getattr(obj, "name", name) != name:
        raise RegistryError(f"{kind} entry point {name!r} points at {ep.value} whose name is {obj.name!r}")
    if inspect.isabstract(obj):
        raise RegistryError(f"{kind} plugin {name!r} ({ep.value}) does not define {', '.join(sorted(obj.__abstractmethods__))}")
    wrong = obj.default_problem() if issubclass(obj, Tuner) else None
    if wrong:
        raise RegistryError(f"tuner plugin {name!r} ({ep.value}): {wrong}")
    return obj


@contextlib.contextmanager
def time_limit(seconds: float, message: str):
    """Raise ``TimeoutError(message)`` in the block after ``seconds`` (main thread only; elsewhere no limit)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def expire(signum, frame):
        raise TimeoutError(message)

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# the package-data table of one-line descriptions, in the top-level package of a plugin's module
DESCRIPTIONS_FILE = "plugins.toml"
SECTIONS = {"plant": "plants", "tuner": "tuners"}


@functools.cache
def _descriptions(package: str) -> dict:
    """The descriptions table shipped in top-level ``package``, found without importing it ({} when none)."""
    import importlib.util
    import tomllib
    from pathlib import Path

    try:
        spec = importlib.util.find_spec(package)  # a top-level name: located, not imported
    except (ImportError, ValueError):
        return {}
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = Path(folder) / DESCRIPTIONS_FILE
        try:
            return tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            continue
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            warnings.warn(f"{path}: unreadable plugin descriptions ({exc})", PluginWarning, stacklevel=3)
            return {}
    return {}


def description(kind: str, name: str) -> str | None:
    """The one-line description of plugin ``name`` from package metadata, without importing it; None when it has none.

    The metadata is a table ``plugins.toml`` in the top-level package of the
    entry point's module, a section per kind keyed by entry-point name::

        [tuners]
        one-plus-one = "A (1+1) evolution strategy with the 1/5 success rule."
    """
    ep = _entry_points(kind)[name]
    text = _descriptions(ep.module.partition(".")[0]).get(SECTIONS[kind], {}).get(name)
    return text if isinstance(text, str) else None


def locatable(kind: str, name: str) -> bool:
    """Whether the top-level module of plugin ``name``'s entry point is installed (located, not imported)."""
    import importlib.util

    try:
        return importlib.util.find_spec(_entry_points(kind)[name].module.partition(".")[0]) is not None
    except (ImportError, ValueError):
        return False


def names(kind: str) -> list[str]:
    """Registered names of ``kind`` ("plant" or "tuner"), without importing any plugin."""
    return list(_entry_points(kind))


def source(kind: str, name: str) -> str:
    """Where the plugin ``name`` comes from: ``module:object``."""
    return _entry_points(kind)[name].value


def _loaded(kind: str) -> dict[str, Any]:
    table = {}
    for name in _entry_points(kind):
        try:
            table[name] = _load(kind, name)
        except RegistryError as exc:
            warnings.warn(str(exc), PluginWarning, stacklevel=3)
    return table


def plants() -> dict[str, Any]:
    """Registered plant families, name -> class (imports every plant plugin; unusable ones warn and are left out)."""
    return _loaded("plant")


def tuners() -> dict[str, Any]:
    """Registered tuners, name -> class (imports every tuner plugin; unusable ones warn and are left out)."""
    return _loaded("tuner")


def refresh() -> None:
    """Forget the cached discovery (after installing a plugin in the same process)."""
    _entry_points.cache_clear()
    _load.cache_clear()
    _descriptions.cache_clear()


def lookup(kind: str, name: str) -> Any:
    """The registered class called ``name`` (imported now), or a one-line UsageError suggesting the closest name."""
    table = _entry_points(kind)
    if name in table:
        return _load(kind, name)
    close = difflib.get_close_matches(name, table, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else f"; valid: {', '.join(table)}"
    raise UsageError(f"unknown {kind} {shown(name)}{hint}")


def make_plant(spec: str):
    """A plant object from a spec string ``NAME[:key=value,...]``."""
    from bench.model.spec import parse_spec

    name, raw = parse_spec(spec)
    return lookup("plant", name).from_params(raw)


def make_tuner(name: str, **params: Any):
    """A tuner object from its registry name and hyper-parameters.

    Each given value must have the type of the parameter's default (an int is
    accepted for a float; None where the tuner's declared range admits it), so
    a typo in a config fails before any work starts.
    """
    cls = lookup("tuner", name)
    known = cls.init_parameters()  # none for a tuner without its own __init__, never object's (*args, **kwargs)
    for key, value in params.items():
        if key not in known:
            raise UsageError(f"tuner {name!r} has no parameter {shown(key)}; valid: {', '.join(known) or '(none)'}")
        default = known[key].default
        optional = value is None and getattr(cls.ranges.get(key), "optional", False)
        if not optional and not type_matches(value, default):
            raise UsageError(f"tuner {name!r}: parameter {key} must be {type(default).__name__}, got {shown(value)}")
    cls.check_params(params)  # the values against the tuner's declared ranges
    try:
        return cls(**params)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"tuner {name!r}: {exc}") from None


def type_matches(value: Any, default: Any) -> bool:
    """True when ``value`` may stand where ``default`` does (None and missing defaults accept anything)."""
    if default is None or default is inspect.Parameter.empty:
        return True
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    if isinstance(default, (tuple, list)):
        return isinstance(value, (tuple, list))
    return isinstance(value, type(default))
