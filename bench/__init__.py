"""tunebench: benchmark PI controller tuning methods over plant suites and seeds."""

__version__ = "0.1.0"
