"""Every figure the README quotes is recomputed here (``make readme`` rewrites them)."""

from __future__ import annotations

import re

import pytest

from tests.readme_figures import GENERATORS, README, console_blocks, generated_blocks, tunebench

TEXT = README.read_text()


def test_the_readme_has_figures_to_check():
    assert len(console_blocks(TEXT)) >= 2
    assert {name for name, _ in generated_blocks(TEXT)} == set(GENERATORS)


@pytest.mark.parametrize("args, shown", console_blocks(TEXT), ids=lambda v: v if "\n" not in v else "")
def test_console_example_matches_the_code(args, shown):
    assert tunebench(args) == shown, f"README example `tunebench {args}` is stale: run `make readme`"


@pytest.mark.slow  # tunes every tuner of the table through the command line; computes a reference
@pytest.mark.parametrize("name, shown", generated_blocks(TEXT), ids=lambda v: v if "\n" not in v else "")
def test_generated_table_matches_the_code(name, shown):
    generated = GENERATORS[name]()
    assert NUMBER.sub("#", generated) == NUMBER.sub("#", shown), f"README block {name!r} is stale: run `make readme`"
    if name == "reference-example":
        # the polish's path, hence its evaluation count, may follow processors' last bits: every number within 1e-3
        numbers = [(float(a), float(b)) for a, b in zip(NUMBER.findall(generated), NUMBER.findall(shown))]
        assert all(a == pytest.approx(b, rel=1e-3) for a, b in numbers), f"README block {name!r} is stale: run `make readme`"
        return
    # a swarm amplifies the last bits in which processors differ (README, "The fuzzy PI"): the words
    # of the table must match exactly, its costs (third column) within 2 % and its gains within 10 %
    for new, old in zip(generated.splitlines()[2:], shown.splitlines()[2:]):
        cost_new, *gains_new = (float(x) for x in NUMBER.findall(new.split("|", 3)[3]))
        cost_old, *gains_old = (float(x) for x in NUMBER.findall(old.split("|", 3)[3]))
        assert cost_new == pytest.approx(cost_old, rel=2e-2), f"README table {name!r} is stale: run `make readme` ({new})"
        assert gains_new == pytest.approx(gains_old, rel=0.1, abs=1e-12), f"README table {name!r}: {new} vs {old}"


NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
