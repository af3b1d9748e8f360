"""Tuning: the problem a tuner sees, its constraints, running a tuner, the candidate helpers and the conformance checks."""
