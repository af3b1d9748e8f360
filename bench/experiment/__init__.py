"""Experiments: configuration, the plant suite, seeding, the runner, run folders, isolation of plugins and reference targets."""
