"""One registry for built-in and third-party plugins, fed by entry points.

Groups ``tunebench.plants`` and ``tunebench.tuners``. Built-ins are declared in
this project's own ``pyproject.toml`` exactly like a third-party plugin would
declare them, so there is a single discovery path. Discovery is cached; a name
claimed by two different objects is an error naming both; a plugin that fails
to import is skipped with a :class:`~bench.errors.PluginWarning` naming it.
"""

from __future__ import annotations

import difflib
import functools
import inspect
import warnings
from importlib.metadata import entry_points
from typing import Any

from bench.errors import PluginWarning, UsageError

GROUPS = {"plant": "tunebench.plants", "tuner": "tunebench.tuners"}


class RegistryError(UsageError):
    """Two plugins claim the same name."""


@functools.cache
def _discover(kind: str) -> dict[str, Any]:
    found: dict[str, Any] = {}
    source: dict[str, str] = {}
    for ep in entry_points(group=GROUPS[kind]):
        if ep.name in source:
            if source[ep.name] == ep.value:  # the same distribution seen twice on sys.path
                continue
            raise RegistryError(f"two {kind}s are named {ep.name!r}: {source[ep.name]} and {ep.value}")
        try:
            obj = ep.load()
        except Exception as exc:  # noqa: BLE001 - any import failure of a plugin is reported, not raised
            warnings.warn(
                f"{kind} plugin {ep.name!r} ({ep.value}) failed to import: {type(exc).__name__}: {exc}",
                PluginWarning,
                stacklevel=2,
            )
            continue
        if getattr(obj, "name", ep.name) != ep.name:
            raise RegistryError(f"{kind} entry point {ep.name!r} points at {ep.value} whose name is {obj.name!r}")
        found[ep.name] = obj
        source[ep.name] = ep.value
    return dict(sorted(found.items()))


def plants() -> dict[str, Any]:
    """Registered plant families, name -> class."""
    return _discover("plant")


def tuners() -> dict[str, Any]:
    """Registered tuners, name -> class."""
    return _discover("tuner")


def refresh() -> None:
    """Forget the cached discovery (after installing a plugin in the same process)."""
    _discover.cache_clear()


def lookup(kind: str, name: str) -> Any:
    """The registered class called ``name``, or a one-line UsageError suggesting the closest name."""
    table = _discover(kind)
    if name in table:
        return table[name]
    close = difflib.get_close_matches(name, table, n=1, cutoff=0.5)
    hint = f"; did you mean {close[0]!r}?" if close else f"; valid: {', '.join(table)}"
    raise UsageError(f"unknown {kind} {name!r}{hint}")


def make_plant(spec: str):
    """A plant object from a spec string ``NAME[:key=value,...]``."""
    from bench.spec import parse_spec

    name, raw = parse_spec(spec)
    return lookup("plant", name).from_params(raw)


def make_tuner(name: str, **params: Any):
    """A tuner object from its registry name and hyper-parameters.

    Each given value must have the type of the parameter's default (an int is
    accepted for a float), so a typo in a config fails before any work starts.
    """
    cls = lookup("tuner", name)
    signature = inspect.signature(cls.__init__)
    for key, value in params.items():
        if key not in signature.parameters or key == "self":
            valid = ", ".join(p for p in signature.parameters if p != "self") or "(none)"
            raise UsageError(f"tuner {name!r} has no parameter {key!r}; valid: {valid}")
        default = signature.parameters[key].default
        if not type_matches(value, default):
            raise UsageError(f"tuner {name!r}: parameter {key} must be {type(default).__name__}, got {value!r}")
    if hasattr(cls, "check_params"):  # the values against the tuner's declared ranges
        cls.check_params(params)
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
