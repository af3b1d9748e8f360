"""Plant spec strings: ``NAME[:key=value,...]``, e.g. ``stepper:TH=0.001,R=9``."""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import typing

from bench.model.errors import UsageError, shown

# numbers as they are written in ASCII: Python's float() and int() also read "1_4" (as 14) and full-width digits
PLAIN_NUMBER = re.compile(r"\s*[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?|inf|infinity|nan)\s*", re.IGNORECASE | re.ASCII)
PLAIN_INTEGER = re.compile(r"\s*[+-]?\d+\s*", re.ASCII)


def read_number(text: str, kind: type = float):
    """``float(text)`` (or ``int`` for ``kind`` int) of a number written plainly; a ValueError for any other text.

    Examples
    --------
    >>> read_number("1.4e-3"), read_number("7", int)
    (0.0014, 7)
    >>> read_number("1_4")
    Traceback (most recent call last):
    ...
    ValueError: not a plain number: '1_4'
    """
    if not (PLAIN_INTEGER if kind is int else PLAIN_NUMBER).fullmatch(text):
        raise ValueError(f"not a plain number: {shown(text)}")
    return kind(text)


def fits_double(value) -> bool:
    """Whether the number ``value`` is finite as a double: not NaN or infinite, and no integer beyond 1.8e308."""
    try:
        return math.isfinite(value)
    except OverflowError:  # an int that no double holds
        return False


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """Split a spec string into its name and raw ``key -> value`` strings.

    Examples
    --------
    >>> parse_spec("stepper:TH=0.001,R=9")
    ('stepper', {'TH': '0.001', 'R': '9'})
    """
    name, _, rest = spec.strip().partition(":")
    name = name.strip()
    if not name:
        raise UsageError(f"empty plant name in spec {shown(spec)}; expected NAME[:key=value,...]")
    params: dict[str, str] = {}
    if rest.strip():
        for item in rest.split(","):
            key, sep, value = item.partition("=")
            key, value = key.strip(), value.strip()
            if not sep or not key or not value:
                raise UsageError(f"malformed item {shown(item.strip())} in spec {shown(spec)}; expected key=value")
            if key in params:
                raise UsageError(f"parameter {shown(key)} given twice in spec {shown(spec)}")
            params[key] = value
    return name, params


def coerce_params(owner: str, cls: type, raw: dict[str, str]) -> dict[str, object]:
    """Convert raw spec values to the types of the dataclass fields of ``cls``.

    Raises a one-line :class:`UsageError` naming the valid keys on an unknown key,
    and naming the field on a value that is not a finite number of the right kind.
    """
    fields, hints = field_types(cls)
    out: dict[str, object] = {}
    for key, text in raw.items():
        if key not in fields:
            valid = ", ".join(fields) or "(none)"
            raise UsageError(f"unknown parameter {shown(key)} for {owner}; valid: {valid}")
        kind = hints[key]
        try:
            value = read_number(text, int if kind is int else float)
        except ValueError:
            raise UsageError(
                f"parameter {key} of {owner} must be {'an integer' if kind is int else 'a number'}, got {shown(text)}"
            ) from None
        if not fits_double(value):
            raise UsageError(f"parameter {key} of {owner} must be finite (as a double), got {shown(text)}")
        out[key] = value
    return out


@functools.cache
def field_types(cls: type) -> tuple[list[str], dict[str, object]]:
    """The init fields of the dataclass ``cls`` and its type hints (resolving them costs about a millisecond)."""
    return [f.name for f in dataclasses.fields(cls) if f.init], typing.get_type_hints(cls)


def format_spec(name: str, params: dict[str, object]) -> str:
    """The canonical spec string of a plant: name, then its non-default parameters."""
    if not params:
        return name
    return name + ":" + ",".join(f"{k}={number_text(v)}" for k, v in params.items())


def number_text(value) -> str:
    """The shortest text that reads back as exactly ``value`` (``9`` for 9.0, ``8.1234567``)."""
    text = repr(value)
    return text[:-2] if isinstance(value, float) and text.endswith(".0") else text
