"""The README's figures, recomputed: console examples and generated tables.

Two kinds of block in ``README.md`` carry numbers, and both are rerun here:

* a ``console`` code block whose first line is ``$ .venv/bin/tunebench ARGS``
  (or ``$ tunebench ARGS``) shows that command's exact output;
* a table between ``<!-- generated: NAME -->`` and ``<!-- end generated -->``
  is the output of the generator ``NAME`` below.

``python -m tests.readme_figures`` rewrites both kinds in place (``make readme``);
``tests/test_readme.py`` fails when the README no longer matches the code.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"
CONSOLE = re.compile(r"(```console\n\$ (?:\.venv/bin/)?tunebench (?P<args>[^\n]*)\n)(?P<out>.*?)(```)", re.S)
GENERATED = re.compile(r"(<!-- generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end generated -->)", re.S)


def tunebench(args: str) -> str:
    """The standard output of ``tunebench ARGS``, run in this process."""
    from bench.cli import main

    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        status = main(args.split())
    if status != 0:
        raise RuntimeError(f"tunebench {args} exited {status}")
    return buffer.getvalue()


def tune(tuner: str, plant: str, seed: int) -> dict:
    """The JSON record of ``tunebench tune``."""
    return json.loads(tunebench(f"tune --tuner {tuner} --plant {plant} --seed {seed} --json"))


def controller_text(record: dict) -> str:
    """A tuned controller's parameters, named, at 4 significant digits."""
    return ", ".join(f"{k} = {v:.4g}" for k, v in record["controller"].items() if k != "kind")


def stepper_tuners() -> str:
    """Markdown table: the paper's three methods and their tuned versions on ``stepper``, seeds 0-2."""
    lines = ["| tuner | seed | ITSE | controller |", "|---|---|---|---|"]
    for tuner, seeds in (("hand-pi", [0]), ("fuzzy-pi", [0]), ("pso", [0, 1, 2]), ("fuzzy-pso", [0, 1, 2])):
        for seed in seeds:
            record = tune(tuner, "stepper", seed)
            lines.append(f"| {tuner} | {seed} | {record['cost']:.4g} | {controller_text(record)} |")
    return "\n".join(lines) + "\n"


REFERENCE_ARGS = "reference --plant ah-fotd:T=1 --plant-constraints"


def reference_example() -> str:
    """``tunebench reference`` of the constrained nominal ``ah-fotd:T=1``, computed afresh (an empty user cache), its key
    elided: a text block."""
    import os
    import tempfile
    from unittest import mock

    from bench.experiment.reference import CACHE_ENV

    with tempfile.TemporaryDirectory() as cache, mock.patch.dict(os.environ, {CACHE_ENV: cache}):
        out = tunebench(REFERENCE_ARGS)
    out = re.sub(r"^(key +)\S+$", r"\1...", out, flags=re.M)
    return f"```text\n$ tunebench {REFERENCE_ARGS}\n{out}```\n"


GENERATORS = {"stepper-tuners": stepper_tuners, "reference-example": reference_example}


def console_blocks(text: str) -> list[tuple[str, str]]:
    """(args, shown output) of every console example."""
    return [(m["args"], m["out"]) for m in CONSOLE.finditer(text)]


def generated_blocks(text: str) -> list[tuple[str, str]]:
    """(generator name, shown body) of every generated table."""
    return [(m["name"], m["body"]) for m in GENERATED.finditer(text)]


def regenerate(text: str) -> str:
    """The README with every console example and generated block recomputed."""
    text = CONSOLE.sub(lambda m: m[1] + tunebench(m["args"]) + m[4], text)
    return GENERATED.sub(lambda m: m[1] + GENERATORS[m["name"]]() + m[4], text)


if __name__ == "__main__":  # pragma: no cover
    README.write_text(regenerate(README.read_text()))
    sys.exit(0)
