"""The framework's errors: the user's (UsageError and its kinds: one line on stderr, exit status 2), a plugin's
(PluginError: its traceback and one line, exit status 1, or an error row in a run), and a run's outcomes."""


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
