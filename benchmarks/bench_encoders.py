"""Encoder fwd+bwd: ResNet18 and GroupMamba (paper Tiny and the CPU variant), fp32 vs bf16 autocast.

Sizes: 1x192x640 (the paper's KITTI resolution) and 4x96x320 (the embedded profile's batch). ResNet
also in channels_last memory format; the CPU GroupMamba also with the reference scan (how much the
fast scan buys inside the encoder) and, at the embedded size, with 1 thread (the case's other variants
use the process's thread count, set with ``--threads``). Loss = sum of the mean of every level, so
every level's backward runs. Run: ``.venv/bin/python -m benchmarks --only encoders``.
"""

from __future__ import annotations

import contextlib

import torch

from benchmarks.harness import Case, Variant


def _variant(
    name: str,
    cfg_kwargs: dict,
    shape: tuple[int, ...],
    *,
    bf16: bool = False,
    channels_last: bool = False,
    threads: int | None = None,
) -> Variant:
    def setup():
        from umdepth.models.encoders import EncoderConfig, build_encoder

        torch.manual_seed(0)
        enc = build_encoder(EncoderConfig(**cfg_kwargs)).train()
        x = torch.rand(*shape)
        if channels_last:
            enc = enc.to(memory_format=torch.channels_last)
            x = x.contiguous(memory_format=torch.channels_last)
        return enc, x

    def run(state):
        enc, x = state
        before = torch.get_num_threads()
        if threads is not None:
            torch.set_num_threads(threads)
        try:
            ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
            with ctx:
                feats = enc(x)
                loss = sum(f.float().mean() for f in feats)
            loss.backward()
            enc.zero_grad(set_to_none=True)
        finally:
            torch.set_num_threads(before)

    info = {
        "encoder": cfg_kwargs,
        "input": list(shape),
        "dtype": "bf16 autocast" if bf16 else "float32",
        "channels_last": channels_last,
    }
    if threads is not None:
        info["threads"] = threads
    return Variant(name, run, setup, info)


def cases(quick: bool) -> list[Case]:
    sizes = [(1, 3, 192, 640), (4, 3, 96, 320)]
    if quick:
        sizes = [(1, 3, 64, 64)]
    resnet = {"name": "resnet18"}
    tiny = {"name": "groupmamba_tiny"}
    cpu = {"name": "groupmamba"}
    out = []
    for shape in sizes:
        tag = "x".join(str(s) for s in shape[:1] + shape[2:])
        embedded = shape[0] == 4
        rn = [
            _variant("resnet18 fp32", resnet, shape),
            _variant("resnet18 bf16", resnet, shape, bf16=True),
            _variant("resnet18 fp32 channels_last", resnet, shape, channels_last=True),
            _variant("resnet18 bf16 channels_last", resnet, shape, bf16=True, channels_last=True),
        ]
        if embedded:
            rn.append(_variant("resnet18 fp32 1 thread", resnet, shape, threads=1))
        out.append(Case(f"encoder fwd+bwd resnet18 {tag}", rn, repeats=5, info={"input": list(shape)}))
        out.append(
            Case(
                f"encoder fwd+bwd groupmamba_tiny {tag}",
                [_variant("tiny fp32", tiny, shape), _variant("tiny bf16", tiny, shape, bf16=True)],
                repeats=3,
                info={"input": list(shape)},
            )
        )
        gm = [
            _variant("cpu-variant fp32", cpu, shape),
            _variant("cpu-variant bf16", cpu, shape, bf16=True),
            _variant("cpu-variant fp32 reference scan", {**cpu, "scan_impl": "reference"}, shape),
        ]
        if embedded:
            gm.append(_variant("cpu-variant fp32 1 thread", cpu, shape, threads=1))
        out.append(Case(f"encoder fwd+bwd groupmamba-cpu {tag}", gm, repeats=5, info={"input": list(shape)}))
    return out
