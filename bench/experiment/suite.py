"""The built-in plant suite and the expansion of batch names into plant specs."""

from __future__ import annotations

# One plant of each kind of dynamics: the paper's current loop and machine, lags,
# a wide spread of time constants, an inverse response, delays, a resonance, an integrator.
DEFAULT_SUITE: list[str] = [
    "stepper",
    "grinding",
    "ah-lag:n=4",
    "ah-alpha:a=0.5",
    "ah-nmp:a=1",
    "ah-fotd:T=1",
    "ah-sotd:T=1",
    "ah-osc:w0=2",
    "ah-int:n=1",
]

BATCHES = {"ah-batch": "the whole Åström–Hägglund benchmark batch (34 plants)"}


def expand(spec: str) -> list[str]:
    """``ah-batch`` -> every spec of the Åström–Hägglund batch; any other spec -> ``[spec]``.

    Examples
    --------
    >>> len(expand("ah-batch")), expand("ah-batch")[0], expand("stepper:R=9")
    (34, 'ah-lag:n=1', ['stepper:R=9'])
    """
    if spec.strip() == "ah-batch":
        from plants.astrom import batch_specs

        return batch_specs()
    return [spec]


def canonical_specs(specs) -> list[str]:
    """Each plant's canonical spec, batches expanded, in order (an unknown plant or parameter: a UsageError)."""
    from bench.model import registry

    return [registry.make_plant(spec).spec for given in specs for spec in expand(given)]
