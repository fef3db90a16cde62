"""The peers benchmark's settings and target verdicts: which of our settings run on this CPU, and how each
step-time target is read off one run's paired ratios (no timing here: hand-made rows)."""

from __future__ import annotations

import pytest

import benchmarks.bench_peers as peers
from umdepth.training.precision import Bf16Support


def _row(name: str, ratio: float | None) -> dict:
    row = {"variant": name, "parameters": 1, "trained_parameters": 1, "median_step_s": 1.0}
    if ratio is not None:
        row["paired_ratio_official_over_ours"] = {"median": ratio, "q25": ratio, "q75": ratio, "rounds": [ratio]}
    return row


OURS = {
    "md fp32": ("manydepth", "paper", "fp32"),
    "md cl": ("manydepth", "paper", "fp32-cl"),
    "md embedded": ("manydepth", "embedded", "fp32"),
    "student fp32": ("student", "paper", "fp32"),
    "student cl": ("student", "paper", "fp32-cl"),
}


def test_fp32_target_reads_the_fp32_row_and_fastest_the_best_row_of_the_paper_widths():
    rows = [
        _row(peers.OFFICIAL, None),
        _row("md fp32", 1.4),
        _row("md cl", 1.6),
        _row("md embedded", 2.8),  # faster, but not like for like: never a target's row
        _row("student fp32", 0.9),
        _row("student cl", 1.05),
    ]
    verdicts = {(v["model"], v["settings"]): v for v in peers.target_verdicts(rows, OURS)}
    assert set(verdicts) == {("manydepth", "fp32"), ("manydepth", "fastest"), ("student", "fastest")}
    assert verdicts["manydepth", "fp32"]["variant"] == "md fp32" and verdicts["manydepth", "fp32"]["met"] is False
    assert verdicts["manydepth", "fastest"]["variant"] == "md cl" and verdicts["manydepth", "fastest"]["ratio"] == 1.6
    assert verdicts["student", "fastest"]["variant"] == "student cl" and verdicts["student", "fastest"]["met"] is True


def test_a_target_is_met_at_its_bound_and_missing_without_a_paper_width_row():
    rows = [_row(peers.OFFICIAL, None), _row("md fp32", 2.0)]
    verdicts = peers.target_verdicts(rows, {"md fp32": OURS["md fp32"]})
    assert [(v["settings"], v["met"]) for v in verdicts] == [("fp32", True), ("fastest", False)]
    assert peers.target_verdicts([_row(peers.OFFICIAL, None), _row("md embedded", 3.0)], OURS) == []


@pytest.mark.parametrize("native", [True, False])
def test_bf16_runs_only_where_the_cpu_has_it_natively(monkeypatch, native):
    support = Bf16Support("cpu", native, "CPU flags: test")
    monkeypatch.setattr("umdepth.training.precision.bf16_support", lambda device="cpu", **_: support)
    settings, left_out = peers.settings_here()
    assert ("bf16-cl" in settings) is native and {"fp32", "fp32-cl"} <= set(settings)
    assert (left_out == "") is native and (native or "CPU flags: test" in left_out)
    names = [name for name, *_ in peers._paper_variants(settings)]
    assert len(names) == 2 * len(settings) and len(set(names)) == len(names)
