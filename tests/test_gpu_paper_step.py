"""The GPU step script's path, run on the CPU at the tiny size (no timing asserted), and its error paths."""

from __future__ import annotations

import json

import pytest
import torch

from benchmarks.gpu_paper_step import main
from umdepth.peers import peers_missing


def _run(tmp_path, *extra: str) -> dict:
    out = tmp_path / "gpu.json"
    rc = main(["--device", "cpu", "--tiny", "--steps", "2", "--warmup", "0", "--json", str(out), *extra])
    record = json.loads(out.read_text())
    assert rc == 0, record
    return record


def test_each_variant_runs_in_its_process_and_reports_its_step_memory_and_device(tmp_path):
    record = _run(tmp_path, "--models", "teacher")
    assert record["size"] == {"batch": 1, "height": 64, "width": 64}
    assert record["environment"]["device"] == "cpu" and isinstance(record["environment"]["bf16_native"], bool)
    rows = record["variants"]
    assert [(r["model"], r["precision"]) for r in rows] == [("teacher", "fp32"), ("teacher", "bf16")]
    for r in rows:
        assert len(r["step_s"]) == 2 and r["median_step_s"] > 0 and r["peak_rss_mb"] > 0
        assert r["parameters"] > 0 and torch.isfinite(torch.tensor(r["final_loss"]))


@pytest.mark.slow
def test_the_student_and_the_official_step_run_on_the_same_path(tmp_path):
    if peers_missing():
        pytest.skip(f"the peers extra is not installed: {peers_missing()}")
    rows = _run(tmp_path, "--models", "student,official")["variants"]
    assert [r["variant"] for r in rows] == ["UM-Depth student fp32", "UM-Depth student bf16", "official ManyDepth fp32"]
    assert all(r["median_step_s"] > 0 for r in rows)


def test_an_unknown_model_and_a_missing_gpu_are_named(tmp_path):
    with pytest.raises(SystemExit, match="unknown \\['pose'\\]"):
        main(["--models", "teacher,pose", "--json", str(tmp_path / "x.json")])
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit, match="no CUDA device"):
            main(["--device", "cuda", "--json", str(tmp_path / "x.json")])
    assert not (tmp_path / "x.json").exists()
