"""Every benchmark module runs in ``--quick`` mode (tiny sizes, one repeat): the harness, each case
and each variant execute and the JSON record is complete. No timing is asserted.

The quick runs of the heavier modules (measured 17-50 s each on the shared 2 cores) are
``slow`` (``make test-slow``; ``make bench-quick`` runs the same cases from the command line).
"""

from __future__ import annotations

import json
import pkgutil

import pytest

import benchmarks
from benchmarks.__main__ import main

MODULES = sorted(
    m.name[len("bench_") :] for m in pkgutil.iter_modules(benchmarks.__path__) if m.name.startswith("bench_")
)
#: quick runs too long for the default test run (peers: the official ManyDepth's full-size ResNet18s, ~50 s)
SLOW_MODULES = {"training", "loader", "encoders", "losses", "models", "peers"}
#: the modules of the training / loader / inference cases and what each quick record must hold
EXPECTED_VARIANTS = {
    "training": ["fp32", "bf16", "bf16+cl", "fp32 NaN-fill (before)"],
    "loader": ["loader nw=0", "loader nw=2", "step fp32", "step bf16+cl"],
}


def test_the_training_loader_and_predict_modules_are_registered():
    assert {"training", "loader", "predict"} <= set(MODULES)


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_MODULES else n for n in MODULES])
def test_quick_mode_runs_every_case(name, tmp_path, capsys):
    out = tmp_path / f"{name}.json"
    assert main(["--quick", "--only", name, "--json", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["environment"]["torch"] and record["cases"]
    for case in record["cases"]:
        assert case["variants"][0]["variant"] == case["baseline"]
        for row in case["variants"]:
            assert len(row["times_s"]) == 1 and row["median_s"] > 0  # one repeat, no warm-up
    table = capsys.readouterr().out
    assert all(case["case"] in table for case in record["cases"])
    if name in EXPECTED_VARIANTS:
        assert all([r["variant"] for r in c["variants"]] == EXPECTED_VARIANTS[name] for c in record["cases"])
        images = [r["info"]["images_per_s"] for c in record["cases"] for r in c["variants"]]
        assert all(v > 0 for v in images)  # every variant reports its images/s
    if name == "training":
        assert sorted(c["case"].split()[1] for c in record["cases"]) == ["manydepth", "resnet34", "student", "teacher"]
        student = next(c for c in record["cases"] if c["case"].split()[1] == "student")
        assert set(student["info"]["terms"]) >= {"photometric", "smoothness", "consistency", "triplet", "uncertainty"}
    if name == "step_settings":  # one worker process per variant; each reports the step it timed itself
        rows = record["cases"][0]["variants"]
        assert [r["variant"] for r in rows][0] == "baseline (PASSIVE, earlier kernels, per-tensor Adam)" and rows[0][
            "info"
        ]["earlier_kernels"] is True
        assert all(r["info"]["worker_step_s"] and min(r["info"]["worker_step_s"]) > 0 for r in rows)
    if name == "peers":  # the official step is the baseline; every row has its parameters and paired ratio
        case = record["cases"][0]
        assert case["baseline"] == "official ManyDepth" and "avx512_bf16" in case["info"]["cpu_bf16"]["cpu_flags"]
        assert all(
            r["parameters"] > 0 and ("paired_ratio_official_over_ours" in r) == (i > 0)
            for i, r in enumerate(case["info"]["summary"])
        )
    if name == "predict":
        names = [[r["variant"] for r in c["variants"]] for c in record["cases"]]
        assert ["fp32", "bf16", "bf16+cl"] in names and ["student", "student+teacher+flow+rigid"] in names
