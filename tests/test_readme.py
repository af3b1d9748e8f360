"""Every figure the README quotes is recomputed here (``make readme`` rewrites them)."""

from __future__ import annotations

import pytest

from tests.readme_figures import GENERATORS, README, console_blocks, generated_blocks, tunebench

TEXT = README.read_text()


def test_the_readme_has_figures_to_check():
    assert len(console_blocks(TEXT)) >= 2
    assert {name for name, _ in generated_blocks(TEXT)} == set(GENERATORS)


@pytest.mark.parametrize("args, shown", console_blocks(TEXT), ids=lambda v: v if "\n" not in v else "")
def test_console_example_matches_the_code(args, shown):
    assert tunebench(args) == shown, f"README example `tunebench {args}` is stale: run `make readme`"


@pytest.mark.slow  # tunes every tuner of the table through the command line
@pytest.mark.parametrize("name, shown", generated_blocks(TEXT), ids=lambda v: v if "\n" not in v else "")
def test_generated_table_matches_the_code(name, shown):
    assert GENERATORS[name]() == shown, f"README table {name!r} is stale: run `make readme`"
