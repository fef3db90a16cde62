"""``benchmarks.profile_student --memory``: the activations one step saves for backward, charged to its parts."""

from __future__ import annotations

import pytest

from benchmarks.profile_student import saved_memory


@pytest.mark.parametrize(
    "model, own_parts",
    [
        ("student", {"student encoder (GroupMamba)", "student decoder heads (bins, prompt, sigma^2, refine)"}),
        ("manydepth", {"student encoder (ResNet18)", "student decoder (monodepth2)"}),
    ],
)
def test_every_saved_byte_is_charged_to_one_part_and_the_networks_hold_some(model, own_parts):
    mem = saved_memory("embedded", model)
    parts = mem["saved_mb"]
    assert own_parts <= set(parts) and all(parts[p] > 0 for p in own_parts)
    assert sum(parts.values()) == pytest.approx(mem["saved_total_mb"])
    assert "rest (objective terms, warps, glue)" in parts and mem["peak_rss_mb"] > mem["saved_total_mb"]
    assert list(parts.values()) == sorted(parts.values(), reverse=True)
