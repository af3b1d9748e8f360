"""``tunebench perf --quick --json`` runs every case and reports sane numbers (no timing assertions)."""

import json
import math

from bench.cli import main
from bench.perf import CASES

NUMBERS = ("us_per_candidate", "ns_per_sample_candidate", "baseline_us_per_candidate", "speedup", "from_cache_s")


def test_perf_quick_json_reports_every_case_with_finite_positive_figures(capsys):
    assert main(["perf", "--quick", "--json"]) == 0
    out, _ = capsys.readouterr()
    rows = json.loads(out)
    assert [r["case"] for r in rows] == [c.name for c in CASES] + ["ms-batch64", "tpe-ms", "motpe-3obj"]
    for sampler in (rows.pop(), rows.pop()):
        assert sampler["max_rel_err"] == 0.0 and sampler["met"]  # the lean sampler proposes what Optuna's proposes
        assert math.isclose(sampler["speedup"], sampler["baseline_us_per_candidate"] / sampler["us_per_candidate"], rel_tol=1e-9)
    ms = rows.pop()
    for key in ("us_per_candidate", "baseline_us_per_candidate", "speedup"):
        assert math.isfinite(ms[key]) and ms[key] > 0, key
    assert math.isclose(ms["speedup"], ms["baseline_us_per_candidate"] / ms["us_per_candidate"], rel_tol=1e-9)
    assert 0 <= ms["max_rel_err"] <= 1e-3  # against python-control's response on 1,000 points per decade
    for row, case in zip(rows, CASES):
        assert row["batch"] == case.batch and row["samples"] > 1000
        for key in NUMBERS:
            assert math.isfinite(row[key]) and row[key] > 0, (row["case"], key, row[key])
        # the three speed figures are one measurement in three units
        assert math.isclose(row["ns_per_sample_candidate"] * row["samples"], 1e3 * row["us_per_candidate"], rel_tol=1e-9)
        assert math.isclose(row["speedup"], row["baseline_us_per_candidate"] / row["us_per_candidate"], rel_tol=1e-9)
        assert 0 <= row["max_rel_err"] <= 1e-6, (row["case"], row["max_rel_err"])
        assert row["compile_s"] is None  # --quick skips the cold compilation
