"""The framework's errors: the user's (UsageError and its kinds: one line on stderr, exit status 2), a plugin's
(PluginError: its traceback and one line, exit status 1, or an error row in a run), and a run's outcomes; and how a
message quotes what it got."""

import sys

# the longest repr a message quotes whole
SHOWN_LENGTH = 60
# the longest path (or address) a message writes out whole: a path is often longer than a value
PATH_SHOWN_LENGTH = 200


class UsageError(ValueError):
    """Bad input from the user: a wrong name, a malformed spec or config, a bad number."""


class PluginError(RuntimeError):
    """A plugin returned what its contract does not allow (a linearisation with NaN entries): its fault, not the
    user's, so a case records it as an error row and ``evaluate`` exits 1."""


class NotApplicable(Exception):
    """A tuner's premise does not hold for this plant (e.g. a delay rule on a delay-free plant)."""


class BudgetExceeded(RuntimeError):
    """A tuner asked for more objective evaluations than its budget allows."""


class PluginWarning(UserWarning):
    """A registered plugin could not be loaded; the others still work."""


class TooLarge(UsageError):
    """A request whose grid or table would exceed the memory limit, refused before allocation."""


class NotRepresentable(ValueError):
    """A closed loop whose simulation double precision cannot represent (neither stable nor unstable)."""


class OutputError(UsageError):
    """An output cannot be written: a path that is not a folder, a read-only folder, a full disk, a name too long."""


class RunAborted(RuntimeError):
    """A run that cannot go on (no Dask worker, a lost scheduler); the cases it finished are kept."""


def digit_count(n: int) -> str:
    """``of N digits`` for the integer ``n`` (more than Python writes out: ``of more than 4300 digits``)."""
    try:
        return f"of {len(str(abs(n)))} digits"
    except ValueError:
        return f"of more than {sys.get_int_max_str_digits()} digits"


def shortened(text: str, limit: int) -> str:
    """``text`` as it is, or when longer than ``limit`` characters, its start and its length."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def shown_path(path) -> str:
    """``path`` as a message names it: as it is, or when longer than :data:`PATH_SHOWN_LENGTH`, its start and its
    length (a path of thousands of characters is not written out)."""
    return shortened(str(path), PATH_SHOWN_LENGTH)


def shown(value) -> str:
    """``value`` as a message quotes it: its repr, or when that is longer than :data:`SHOWN_LENGTH`, an integer's
    digit count or the repr's start and its length (a 4,000-digit seed count is not spelt out again)."""
    if isinstance(value, int) and not isinstance(value, bool):
        if -(10**SHOWN_LENGTH) < value < 10**SHOWN_LENGTH and len(text := repr(value)) <= SHOWN_LENGTH:
            return text
        return f"an integer {digit_count(value)}"
    try:
        text = repr(value)
    except ValueError:  # a list or table holding an integer of more digits than Python writes out
        return f"a {type(value).__name__} holding an integer of more than {sys.get_int_max_str_digits()} digits"
    return shortened(text, SHOWN_LENGTH)
