"""The README's "Add a tuner" example, registered only through an entry point, is a full tuner.

The test installs exactly the code and the entry-point line that README.md
shows, so the documentation cannot drift from what works.
"""

import pytest

from bench import check_tuner

from bench.model import registry
from tests.conftest import cli_json as tunebench, readme_plugin_example


def readme_example() -> tuple[str, str, str]:
    """``(module source, entry-point name, target)`` from the README's "Add a tuner" section."""
    return readme_plugin_example("Add a tuner", "tunebench.tuners")


@pytest.fixture
def plugin(install_plugin):
    source, name, target = readme_example()
    assert 15 <= len(source.strip().splitlines()) <= 35  # "about 20 lines"
    install_plugin(target.split(":")[0], source, {"tunebench.tuners": {name: target}})
    return name


def test_the_readme_plugin_shows_up_in_list_and_runs_in_tune(plugin):
    assert plugin in tunebench("list", "--json")["tuners"]
    record = tunebench("tune", "--tuner", plugin, "--plant", "stepper", "--budget", "30", "--seed", "1", "--json")
    assert record["tuner"] == plugin and record["status"] == "ok" and record["n_evals"] == 30
    assert record["cost"] < 2.75e-5  # beats the paper's hand gains (ITSE 2.75e-5) within 30 evaluations


def test_the_readme_plugin_passes_the_conformance_checks(plugin):
    cls = registry.tuners()[plugin]
    assert cls.__module__ == "my_tuners"
    check_tuner(cls)


def test_without_the_entry_point_the_plugin_is_unknown():
    _, name, _ = readme_example()
    assert name not in registry.tuners()
