"""A name means one thing across the project: the names that once meant two things each keep one meaning."""

import dataclasses
import importlib

import pytest

from bench.model import registry


@pytest.mark.parametrize("module, name, meaning", [
    ("bench.experiment.runner", "Case", "the key of one benchmark case"),
    ("bench.experiment.runner", "run_case", "tune and assess one benchmark case"),
    ("bench.reporting.stats", "verdict", "the statistical verdict of a comparison"),
    ("bench.model.registry", "lookup", "the registered plugin class of a name"),
])  # fmt: skip
def test_each_name_is_defined_in_one_module_only(module, name, meaning):
    owners = [m for m in ("bench.experiment.runner", "bench.perf", "bench.reporting.stats", "bench.model.registry", "bench.loop.fuzzy", "bench.experiment.execution")
              if name in vars(importlib.import_module(m)) and getattr(importlib.import_module(m), name).__module__ == m]  # fmt: skip
    assert owners == [module], f"{name} ({meaning}) is defined in {owners}"


def test_every_plant_spread_maps_its_own_parameters_to_a_relative_half_width():
    modules = {cls.__module__ for cls in registry.plants().values()}
    spreads = {m: vars(importlib.import_module(m))["SPREAD"] for m in modules if "SPREAD" in vars(importlib.import_module(m))}
    assert spreads, "no plant module declares a SPREAD"
    for module, spread in spreads.items():
        fields = {f.name for cls in registry.plants().values() if cls.__module__ == module for f in dataclasses.fields(cls)}
        assert isinstance(spread, dict) and set(spread) <= fields, module
        assert all(0 < v < 1 for v in spread.values()), module
