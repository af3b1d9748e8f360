"""The README's "Add a plant" example, registered only through an entry point, is a full plant.

The test installs exactly the code and the entry-point line that README.md
shows, lists it, tunes it, and runs the plant checks on it.
"""

import re

import numpy as np
import pytest

from bench import NonlinearInstance, check_plant

from bench.simulation import engine

from bench.model import registry
from tests.conftest import cli_json as tunebench, readme_plugin_example


def readme_example() -> tuple[str, str, str]:
    """``(module source, entry-point name, target)`` from the README's "Add a plant" section."""
    return readme_plugin_example("Add a plant", "tunebench.plants")


@pytest.fixture
def plugin(install_plugin, request):
    source, name, target = readme_example()
    assert 25 <= len(source.strip().splitlines()) <= 45  # "about 30 lines"
    assert not re.search(r"^(from|import) (?!bench\b|math\b|dataclasses\b)", source, re.M)  # bench is the only library
    # one folder for every test and run: the engine's loop compiled for the plant comes from numba's cache
    install_plugin(target.split(":")[0], source, {"tunebench.plants": {name: target}},
                   folder=request.config.cache.mkdir("readme-plant"))  # fmt: skip
    return name


def test_the_readme_plant_shows_up_in_list_and_is_tuned(plugin):
    assert plugin in tunebench("list", "--json")["plants"]
    hand = tunebench("evaluate", "--plant", plugin, "--kp", "0.5", "--ki", "0.0625", "--json")
    record = tunebench("tune", "--tuner", "random-search", "--plant", plugin, "--budget", "30", "--seed", "1", "--json")
    assert record["plant"] == plugin and record["status"] == "ok" and record["n_evals"] == 30
    assert hand["stable"] is True and record["cost"] < hand["ITSE"]  # 30 random gains beat the cautious hand gains


def test_the_readme_plant_passes_the_plant_checks(plugin):
    cls = registry.plants()[plugin]
    assert cls.__module__ == "my_plants"
    check_plant(cls)


def test_the_readme_tank_settles_where_inflow_meets_outflow(plugin):
    inst = registry.make_plant(plugin).instance()
    assert isinstance(inst, NonlinearInstance)
    sim = engine.simulate(inst, [inst.hand_gains], store=True)
    _, c = inst.model.data  # (area, outflow coefficient)
    # at rest the level is the reference and the valve passes what the orifice lets out, c sqrt(1)
    assert sim.stable[0] and sim.y[0, -1] == pytest.approx(1.0, abs=1e-3) and sim.u[0, -1] == pytest.approx(c, rel=1e-2)
    assert np.abs(sim.u).max() <= inst.u_limit and np.all(sim.y[0] >= 0.0)


def test_without_the_entry_point_the_plant_is_unknown():
    _, name, _ = readme_example()
    assert name not in registry.plants()
