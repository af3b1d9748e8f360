# Logging configuration handed to pyswarms through LOG_CFG (see tuners/pso.py).
# "incremental: true" makes it a no-op: pyswarms neither writes ./report.log nor
# reconfigures the root logger, and handlers installed by the host stay in place.
version: 1
incremental: true
