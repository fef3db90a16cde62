"""Encoders: interface contract, ResNet (torchvision names, counts, multi-image), GroupMamba, weights."""

from __future__ import annotations

import pytest
import torch

from umdepth.models.encoders import EncoderConfig, build_encoder
from umdepth.models.encoders.groupmamba import (
    DropPath,
    GroupMambaEncoder,
    GroupMambaLayer,
    from_direction,
    to_direction,
)
from umdepth.models.encoders.resnet import ResNetEncoder
from umdepth.models.scan import selective_scan_reference
from umdepth.models.weights import WeightsError, load_weights, read_state_dict
from umdepth.schema import ConfigError, from_dict

SMALL_GM = dict(name="groupmamba", stem_channels=8, dims=(16, 32, 32, 48), depths=(1, 1, 1, 1), mlp_ratios=(2, 2, 2, 2))

torch.manual_seed(0)


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def torchvision_resnet_keys(blocks: tuple[int, ...]) -> list[str]:
    """The state-dict keys of torchvision's BasicBlock ResNet, written out from its naming scheme."""

    def bn(prefix: str) -> list[str]:
        return [f"{prefix}.{s}" for s in ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")]

    keys = ["conv1.weight", *bn("bn1")]
    for i, n in enumerate(blocks, start=1):
        for j in range(n):
            p = f"layer{i}.{j}"
            keys += [f"{p}.conv1.weight", *bn(f"{p}.bn1"), f"{p}.conv2.weight", *bn(f"{p}.bn2")]
            if j == 0 and i > 1:
                keys += [f"{p}.downsample.0.weight", *bn(f"{p}.downsample.1")]
    return keys + ["fc.weight", "fc.bias"]


# ---------------------------------------------------------------- config --------------------------


def test_config_from_dict_and_errors():
    cfg = from_dict(EncoderConfig, {"name": "resnet18", "width": 0.5}, "model.encoder")
    assert cfg.name == "resnet18" and cfg.width == 0.5
    with pytest.raises(ConfigError, match="model.encoder.name"):
        from_dict(EncoderConfig, {"name": "resnet50"}, "model.encoder")
    with pytest.raises(ConfigError, match="model.encoder.dims"):
        from_dict(EncoderConfig, {"name": "resnet18", "dims": [8, 8, 8, 8]}, "model.encoder")
    with pytest.raises(ConfigError, match="model.encoder.weights"):
        from_dict(EncoderConfig, {"name": "resnet18", "width": 0.5, "weights": "x.pth"}, "model.encoder")
    with pytest.raises(ConfigError, match="dims\\[1\\]"):
        from_dict(EncoderConfig, {"name": "groupmamba", "dims": [16, 18, 20, 24]}, "model.encoder")
    with pytest.raises(ConfigError, match="dims\\[0\\]"):
        from_dict(EncoderConfig, {"name": "groupmamba", "dims": [8, 16, 16, 16]}, "model.encoder")
    with pytest.raises(ConfigError, match="depths"):
        from_dict(EncoderConfig, {"name": "groupmamba", "depths": [1, 1, 1]}, "model.encoder")
    with pytest.raises(ConfigError, match="stem_channels"):
        from_dict(EncoderConfig, {"name": "groupmamba_tiny", "stem_channels": 16}, "model.encoder")
    with pytest.raises(ConfigError, match="width"):
        from_dict(EncoderConfig, {"name": "groupmamba", "width": 0.5}, "model.encoder")


# ---------------------------------------------------------------- ResNet --------------------------


def test_resnet18_parameter_count_matches_torchvision_without_fc():
    enc = build_encoder(EncoderConfig(name="resnet18"))
    # torchvision resnet18: 11,689,512 parameters, fc has 512 * 1000 + 1000 = 513,000.
    assert n_params(enc) == 11_176_512
    assert n_params(build_encoder(EncoderConfig(name="resnet34"))) == 21_797_672 - 513_000


def test_resnet_state_dict_keys_are_torchvision_names():
    enc = ResNetEncoder(18)
    expected = [k for k in torchvision_resnet_keys((2, 2, 2, 2)) if not k.startswith("fc.")]
    assert list(enc.state_dict()) == expected
    enc34 = ResNetEncoder(34)
    assert sorted(enc34.state_dict()) == sorted(
        k for k in torchvision_resnet_keys((3, 4, 6, 3)) if not k.startswith("fc.")
    )


@pytest.mark.parametrize("name,width", [("resnet18", 1.0), ("resnet18", 0.25), ("resnet34", 0.125)])
def test_resnet_level_shapes(name, width):
    enc = build_encoder(EncoderConfig(name=name, width=width))
    assert enc.reductions == (2, 4, 8, 16, 32)
    base = (64, 64, 128, 256, 512)
    assert enc.channels == tuple(max(4, round(c * width)) for c in base)
    x = torch.rand(2, 3, 64, 96)
    feats = enc(x)
    assert [tuple(f.shape) for f in feats] == [(2, c, 64 // r, 96 // r) for c, r in zip(enc.channels, enc.reductions)]


def test_forward_until_and_after_compose_to_forward():
    enc = build_encoder(EncoderConfig(name="resnet18", width=0.25)).eval()
    x = torch.rand(1, 3, 64, 64)
    lvl = enc.level_of(4)
    assert lvl == 1
    full = enc(x)
    head = enc.forward_until(x, lvl)
    assert len(head) == lvl + 1
    resumed = enc.forward_after(head, lvl)
    for a, b in zip(full, resumed):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    # A replaced H/4 feature changes only the deeper levels.
    replaced = list(head)
    replaced[lvl] = head[lvl] + 1.0
    out = enc.forward_after(replaced, lvl)
    torch.testing.assert_close(out[0], full[0], rtol=0, atol=0)
    assert out[lvl] is replaced[lvl]
    assert not torch.allclose(out[lvl + 1], full[lvl + 1])


def test_interface_errors():
    enc = build_encoder(EncoderConfig(name="resnet18", width=0.25))
    with pytest.raises(ValueError, match="reduction"):
        enc.level_of(3)
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        enc(torch.rand(1, 6, 64, 64))
    with pytest.raises(ValueError, match="multiples of 32"):
        enc(torch.rand(1, 3, 48, 64))
    with pytest.raises(ValueError, match="level"):
        enc.forward_until(torch.rand(1, 3, 64, 64), 5)
    feats = enc.forward_until(torch.rand(1, 3, 64, 64), 1)
    with pytest.raises(ValueError, match=r"feats\[1\]"):
        enc.forward_after([feats[0], torch.rand(1, 7, 16, 16)], 1)
    with pytest.raises(ValueError, match="at least 3"):
        enc.forward_after(feats, 2)


def test_input_normalisation_choices():
    x = torch.full((1, 3, 32, 32), 0.45)
    assert torch.count_nonzero(build_encoder(EncoderConfig(name="resnet18", width=0.25)).normalize(x)) == 0
    img = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1).expand(1, 3, 32, 32)
    gm = build_encoder(EncoderConfig(name="groupmamba", dims=(16, 16, 16, 16), depths=(1, 1, 1, 1), stem_channels=4))
    assert gm.normalize(img).abs().max() < 1e-6
    raw = build_encoder(EncoderConfig(name="resnet18", width=0.25, input_norm="none"))
    assert raw.normalize(x) is x


def _fake_torchvision_checkpoint(tmp_path, wrap=None):
    """A torchvision-named resnet18 state dict with random values (and the fc keys), saved to disk."""
    donor = ResNetEncoder(18)
    with torch.no_grad():
        for p in donor.parameters():
            p.normal_()
    sd = dict(donor.state_dict())
    sd["fc.weight"] = torch.randn(1000, 512)
    sd["fc.bias"] = torch.randn(1000)
    path = tmp_path / "resnet18.pth"
    torch.save(sd if wrap is None else wrap(sd), path)
    return path, sd


def test_resnet_loads_torchvision_checkpoint_by_path_reporting_only_fc(tmp_path):
    path, sd = _fake_torchvision_checkpoint(tmp_path)
    enc = ResNetEncoder(18)
    report = load_weights(enc, path)
    assert sorted(report.unexpected) == ["fc.bias", "fc.weight"]
    assert report.missing == ()
    for k, v in enc.state_dict().items():
        torch.testing.assert_close(v, sd[k], rtol=0, atol=0)
    # build_encoder loads the same file through the config.
    built = build_encoder(EncoderConfig(name="resnet18", weights=str(path)))
    torch.testing.assert_close(built.layer4[1].conv2.weight, sd["layer4.1.conv2.weight"], rtol=0, atol=0)


def test_checkpoint_wrappers_and_module_prefix(tmp_path):
    path, sd = _fake_torchvision_checkpoint(
        tmp_path, wrap=lambda d: {"epoch": 3, "state_dict": {f"module.{k}": v for k, v in d.items()}}
    )
    loaded = read_state_dict(path)
    assert set(loaded) == set(sd)


def test_multi_image_resnet_repeats_conv1_like_monodepth2(tmp_path):
    path, sd = _fake_torchvision_checkpoint(tmp_path)
    pose = build_encoder(EncoderConfig(name="resnet18", num_input_images=2, weights=str(path))).eval()
    mono = build_encoder(EncoderConfig(name="resnet18", weights=str(path))).eval()
    assert pose.conv1.weight.shape == (64, 6, 7, 7)
    torch.testing.assert_close(pose.conv1.weight, torch.cat([sd["conv1.weight"]] * 2, 1) / 2, rtol=0, atol=0)
    # Two identical frames through the pose encoder == one frame through the RGB encoder.
    x = torch.rand(1, 3, 64, 64)
    want = mono(x)[0]
    torch.testing.assert_close(pose(torch.cat([x, x], 1))[0], want, rtol=1e-5, atol=1e-5 * want.abs().max().item())


def test_weight_loading_errors(tmp_path):
    enc = ResNetEncoder(18, width=0.25)
    with pytest.raises(FileNotFoundError, match="nowhere.pth"):
        load_weights(enc, tmp_path / "nowhere.pth")
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(WeightsError, match="junk.pth"):
        load_weights(enc, junk)
    path, sd = _fake_torchvision_checkpoint(tmp_path)
    with pytest.raises(
        WeightsError, match=r"shape mismatch.*conv1.weight \(module \(16, 3, 7, 7\), checkpoint \(64, 3, 7, 7\)\)"
    ):
        load_weights(enc, path)
    full = ResNetEncoder(18)
    partial = {k: v for k, v in sd.items() if not k.startswith("layer4.")}
    partial["extra.head.weight"] = torch.zeros(3)
    torch.save(partial, tmp_path / "partial.pth")
    with pytest.raises(
        WeightsError, match=r"missing key\(s\): layer4\.0\.conv1\.weight.*unexpected key\(s\): extra\.head\.weight"
    ):
        load_weights(full, tmp_path / "partial.pth")


# ---------------------------------------------------------------- GroupMamba ----------------------


def test_groupmamba_tiny_parameter_count_and_official_names():
    enc = build_encoder(EncoderConfig(name="groupmamba_tiny"))
    assert n_params(enc) == 20_462_224
    assert round(n_params(enc) / 1e6, 2) == 20.46
    assert enc.channels == (64, 128, 348, 448) and enc.reductions == (4, 8, 16, 32)
    shapes = {k: tuple(v.shape) for k, v in enc.state_dict().items()}
    expected = {
        "patch_embed1.conv.0.weight": (32, 3, 7, 7),
        "patch_embed1.conv.1.running_var": (32,),
        "patch_embed1.conv.3.weight": (32, 32, 3, 3),
        "patch_embed1.conv.7.bias": (32,),
        "patch_embed1.proj.weight": (64, 32, 3, 3),
        "patch_embed1.proj.bias": (64,),
        "patch_embed1.norm.weight": (64,),
        "patch_embed2.proj.weight": (128, 64, 3, 3),
        "block1.0.norm2.weight": (64,),
        "block1.0.attn.fc1.weight": (4, 64),
        "block1.0.attn.fc2.bias": (64,),
        "block1.0.attn.norm.weight": (64,),
        "block1.0.attn.proj.weight": (64, 64),
        "block1.0.attn.skip_scale": (1,),
        "block1.0.attn.mamba_g1.in_proj.weight": (32, 16),
        "block1.0.attn.mamba_g1.conv2d.weight": (16, 1, 3, 3),
        "block1.0.attn.mamba_g1.conv2d.bias": (16,),
        "block1.0.attn.mamba_g2.x_proj_weight": (1, 1 + 2, 16),
        "block1.0.attn.mamba_g3.dt_projs_weight": (1, 16, 1),
        "block1.0.attn.mamba_g4.dt_projs_bias": (1, 16),
        "block1.0.attn.mamba_g4.A_logs": (16, 1),
        "block1.0.attn.mamba_g4.Ds": (16,),
        "block1.0.attn.mamba_g4.out_norm.bias": (16,),
        "block1.0.attn.mamba_g4.out_proj.weight": (16, 16),
        "block1.2.mlp.fc1.weight": (512, 64),
        "block1.2.mlp.dwconv.dwconv.weight": (512, 1, 3, 3),
        "block1.2.mlp.fc2.bias": (64,),
        "block3.8.attn.mamba_g2.x_proj_weight": (1, 6 + 2, 87),  # d = 348 / 4, dt_rank = ceil(87 / 16)
        "block4.2.mlp.fc1.weight": (1792, 448),
        "norm4.weight": (448,),
    }
    for key, shape in expected.items():
        assert shapes.get(key) == shape, key
    assert (
        "block1.3.norm2.weight" not in shapes
        and "block3.8.norm2.weight" in shapes
        and "block4.2.norm2.weight" in shapes
    )
    assert not any(k.startswith(("head", "dist_head", "post_network")) for k in shapes)


def test_groupmamba_cpu_variant_size():
    enc = build_encoder(EncoderConfig())  # the config default: the embedded profile's encoder
    assert enc.channels == (32, 64, 128, 192)
    assert 1.1e6 < n_params(enc) < 1.2e6


def test_groupmamba_level_shapes_and_resume():
    enc = build_encoder(EncoderConfig(**SMALL_GM)).eval()
    x = torch.rand(2, 3, 64, 96)
    feats = enc(x)
    assert [tuple(f.shape) for f in feats] == [(2, c, 64 // r, 96 // r) for c, r in zip(enc.channels, enc.reductions)]
    lvl = enc.level_of(4)
    assert lvl == 0
    resumed = enc.forward_after(enc.forward_until(x, lvl), lvl)
    for a, b in zip(feats, resumed):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_groupmamba_tiny_paper_resolution_shapes():
    enc = build_encoder(EncoderConfig(name="groupmamba_tiny")).eval()
    with torch.no_grad():
        feats = enc(torch.rand(1, 3, 192, 640))
    assert [tuple(f.shape) for f in feats] == [(1, 64, 48, 160), (1, 128, 24, 80), (1, 348, 12, 40), (1, 448, 6, 20)]


def test_scan_directions_explicit_order_and_roundtrip():
    h, w = 2, 3
    x = (10 * torch.arange(h)[:, None] + torch.arange(w)[None]).float().view(1, 1, h, w)
    orders = {0: [0, 1, 2, 10, 11, 12], 1: [0, 10, 1, 11, 2, 12], 2: [12, 11, 10, 2, 1, 0], 3: [12, 2, 11, 1, 10, 0]}
    for k, order in orders.items():
        assert to_direction(x, k)[0, :, 0].tolist() == order
        feat = torch.randn(2, 5, h, w)
        torch.testing.assert_close(
            from_direction(to_direction(feat, k), k, h, w), feat.permute(0, 2, 3, 1), rtol=0, atol=0
        )


def _layer_by_hand(layer: GroupMambaLayer, x: torch.Tensor) -> torch.Tensor:
    """The Modulated Group Mamba layer written out per group, each scanned on its own (G = 1) with index
    permutations."""
    b, h, w, c = x.shape
    d = c // 4
    y = layer.norm(x)
    ca = torch.sigmoid(layer.fc2(torch.relu(layer.fc1(y.reshape(b, h * w, c).mean(1)))))
    grid = torch.arange(h * w).view(h, w)
    orders = [grid.flatten(), grid.t().flatten(), grid.flatten().flip(0), grid.t().flatten().flip(0)]
    outs = []
    for k, br in enumerate(layer.branches()):
        xs, z = br.in_proj(y[..., k * d : (k + 1) * d]).chunk(2, -1)
        xs = torch.nn.functional.silu(br.conv2d(xs.permute(0, 3, 1, 2))).flatten(2)  # (b, d, L) row-major
        u = xs[:, :, orders[k]]
        dbl = torch.einsum("cd,bdl->bcl", br.x_proj_weight[0], u)
        dt, Bs, Cs = torch.split(dbl, [br.dt_rank, br.d_state, br.d_state], dim=1)
        dt = torch.einsum("dr,brl->bdl", br.dt_projs_weight[0], dt)
        ys = selective_scan_reference(
            u, dt, -torch.exp(br.A_logs), Bs[:, None], Cs[:, None], br.Ds, br.dt_projs_bias[0]
        )
        row = torch.empty_like(ys)
        row[:, :, orders[k]] = ys  # back to row-major
        row = row.transpose(1, 2).reshape(b, h, w, d)
        outs.append(br.out_proj(br.out_norm(row) * torch.nn.functional.silu(z)))
    out = torch.cat(outs, -1) * layer.skip_scale * y * ca[:, None, None, :]
    return layer.proj(layer.norm(out))


@pytest.mark.parametrize("impl", ["fast", "reference"])
def test_group_mamba_layer_matches_per_group_computation(impl):
    torch.manual_seed(1)
    layer = GroupMambaLayer(32, scan_impl=impl)
    with torch.no_grad():  # non-trivial parameters everywhere
        for p in layer.parameters():
            p.add_(0.1 * torch.randn_like(p))
    x = torch.randn(2, 3, 5, 32)
    torch.testing.assert_close(layer(x), _layer_by_hand(layer, x), rtol=1e-5, atol=1e-5)


def test_groupmamba_fast_and_reference_scans_agree_with_gradients():
    torch.manual_seed(2)
    fast = build_encoder(EncoderConfig(**SMALL_GM, scan_impl="fast"))
    ref = build_encoder(EncoderConfig(**SMALL_GM, scan_impl="reference"))
    ref.load_state_dict(fast.state_dict())
    x = torch.rand(1, 3, 64, 32)
    out_f, out_r = fast(x), ref(x)
    for a, b in zip(out_f, out_r):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    sum(f.square().mean() for f in out_f).backward()
    sum(f.square().mean() for f in out_r).backward()
    params_r = dict(ref.named_parameters())
    for name, p in fast.named_parameters():
        assert p.grad is not None, name
        torch.testing.assert_close(p.grad, params_r[name].grad, rtol=1e-4, atol=1e-6)


def test_groupmamba_bf16_autocast_close_to_fp32():
    enc = build_encoder(EncoderConfig(**SMALL_GM)).eval()
    x = torch.rand(1, 3, 32, 64)
    with torch.no_grad():
        ref = enc(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = enc(x)
    for a, b in zip(low, ref):
        assert torch.isfinite(a.float()).all()
        assert (a.float() - b).abs().mean() < 0.05 * b.abs().mean()


def test_groupmamba_loads_official_style_checkpoint_reporting_classifier(tmp_path):
    donor = build_encoder(EncoderConfig(**SMALL_GM))
    with torch.no_grad():
        for p in donor.parameters():
            p.normal_()
    sd = dict(donor.state_dict())
    tail = {
        "post_network.0.attn.proj.weight": torch.randn(48, 48),
        "post_network.0.norm1.weight": torch.randn(48),
        "head.weight": torch.randn(1000, 48),
        "head.bias": torch.randn(1000),
        "dist_head.weight": torch.randn(1000, 48),
        "dist_head.bias": torch.randn(1000),
    }
    torch.save({"model": {**sd, **tail}, "epoch": 299}, tmp_path / "groupmamba.pth")  # DeiT-style wrapper
    enc = build_encoder(EncoderConfig(**SMALL_GM))
    report = load_weights(enc, tmp_path / "groupmamba.pth")
    assert sorted(report.unexpected) == sorted(tail) and report.missing == ()
    for k, v in enc.state_dict().items():
        torch.testing.assert_close(v, sd[k], rtol=0, atol=0)
    tiny_sd = {k: v for k, v in sd.items() if k != "norm4.weight"}
    torch.save(tiny_sd, tmp_path / "short.pth")
    with pytest.raises(WeightsError, match=r"1 missing key\(s\): norm4.weight"):
        build_encoder(EncoderConfig(**SMALL_GM, weights=str(tmp_path / "short.pth")))


def test_groupmamba_multi_image_input_and_errors():
    enc = build_encoder(EncoderConfig(**SMALL_GM, num_input_images=2))
    assert enc.patch_embed1.conv[0].in_channels == 6
    assert enc(torch.rand(1, 6, 32, 32))[-1].shape == (1, 48, 1, 1)
    with pytest.raises(ValueError, match="multiple of 4"):
        GroupMambaLayer(30)
    with pytest.raises(ValueError, match="4 stages"):
        GroupMambaEncoder(dims=(16, 32, 32), depths=(1, 1, 1), mlp_ratios=(2, 2, 2))


def test_drop_path_is_per_sample_and_training_only():
    dp = DropPath(0.5)
    x = torch.ones(64, 3, 2)
    torch.manual_seed(0)
    y = dp.train()(x)
    per_sample = y.flatten(1)
    assert set(per_sample[:, 0].tolist()) == {0.0, 2.0}  # dropped or rescaled by 1 / keep
    assert (per_sample == per_sample[:, :1]).all()  # one decision per sample
    assert dp.eval()(x) is x
    with pytest.raises(ValueError, match="drop_path"):
        DropPath(1.0)


def _official_style_checkpoint(path, cfg: EncoderConfig) -> dict[str, torch.Tensor]:
    """A small GroupMamba checkpoint in the official key names, with stage norms far from identity."""
    torch.manual_seed(3)
    donor = build_encoder(cfg)
    with torch.no_grad():
        for p in donor.parameters():
            p.add_(0.2 * torch.randn_like(p))
        for i in range(1, 5):  # per-channel affine of the stage norms: what patch_embed{i+1} was trained to see
            getattr(donor, f"norm{i}").weight.uniform_(0.5, 2.0)
            getattr(donor, f"norm{i}").bias.uniform_(-1.0, 1.0)
    sd = dict(donor.state_dict())
    assert {"norm1.weight", "norm1.bias", "patch_embed2.proj.weight", "patch_embed2.norm.weight"} <= set(sd)
    torch.save({"model": sd}, path)
    return sd


def _official_stage_input(tokens: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """The official placement, written out: (B, C, h, w) stage output -> LayerNorm over C (eps 1e-6) -> patch embed."""
    mean = tokens.mean(dim=1, keepdim=True)
    var = tokens.var(dim=1, unbiased=False, keepdim=True)
    return (tokens - mean) / torch.sqrt(var + 1e-6) * weight.view(1, -1, 1, 1) + bias.view(1, -1, 1, 1)


class _FeaturesOut(torch.nn.Module):
    def forward(self, feats, scales=None):
        return feats


def test_student_feeds_groupmamba_stage2_a_stage_norm_output_like_the_official_forward(tmp_path):
    from umdepth.models.student import Student

    sd = _official_style_checkpoint(tmp_path / "gm.pth", EncoderConfig(**SMALL_GM))
    enc = build_encoder(EncoderConfig(**SMALL_GM, weights=str(tmp_path / "gm.pth"))).eval()
    torch.testing.assert_close(enc.norm1.bias, sd["norm1.bias"], rtol=0, atol=0)
    student = Student(enc, _FeaturesOut(), num_depth_bins=8).eval()
    seen: dict[str, torch.Tensor] = {}
    enc.patch_embed2.register_forward_pre_hook(lambda m, args: seen.__setitem__("stage2_in", args[0].detach().clone()))
    student.reduce.register_forward_hook(lambda m, args, out: seen.__setitem__("reduced", out.detach().clone()))
    g = torch.Generator().manual_seed(0)
    image = torch.rand(2, 3, 64, 96, generator=g)
    lookup = torch.roll(image, shifts=2, dims=3)
    T = torch.eye(4).repeat(2, 1, 1)
    T[:, 2, 3] = 0.3
    K = torch.eye(4).repeat(2, 1, 1)
    K[:, 0, 0], K[:, 0, 2], K[:, 1, 1], K[:, 1, 2] = 0.58 * 96, 48, 1.92 * 64, 32
    with torch.no_grad():
        feats = student(image, lookup, T, K).decoder
    x2 = seen["stage2_in"]
    # The official model's patch_embed2 sees norm1's output; the fused stride-4 feature takes its place.
    expected = _official_stage_input(seen["reduced"], sd["norm1.weight"], sd["norm1.bias"])
    torch.testing.assert_close(x2, expected, rtol=1e-4, atol=1e-4)
    # the same property without the reference: undoing norm1's affine leaves per-token mean 0, std 1
    z = (x2 - sd["norm1.bias"].view(1, -1, 1, 1)) / sd["norm1.weight"].view(1, -1, 1, 1)
    live = seen["reduced"].std(dim=1) > 1e-2  # a token the ReLU zeroed entirely normalises to 0
    assert live.float().mean() > 0.9
    assert z.mean(dim=1)[live].abs().max() < 1e-4
    torch.testing.assert_close(z.std(dim=1, unbiased=False)[live], torch.ones_like(z[:, 0][live]), rtol=0, atol=1e-3)
    # what the decoder gets at stride 4 is the tensor that went into stage 2
    torch.testing.assert_close(feats[0], x2, rtol=0, atol=0)


def test_replacement_is_unchanged_for_resnet_and_stage_normalised_for_groupmamba():
    res = build_encoder(EncoderConfig(name="resnet18", width=0.25))
    f = torch.relu(torch.randn(1, res.channels[1], 8, 8))
    assert res.normalize_replacement(1, f) is f  # ResNet stages end in a ReLU, like the reduce conv
    gm = build_encoder(EncoderConfig(**SMALL_GM))
    with torch.no_grad():
        gm.norm1.weight.uniform_(0.5, 2.0)
        gm.norm1.bias.uniform_(-1.0, 1.0)
    f = torch.relu(torch.randn(1, gm.channels[0], 8, 8))
    torch.testing.assert_close(
        gm.normalize_replacement(0, f), _official_stage_input(f, gm.norm1.weight, gm.norm1.bias), rtol=1e-5, atol=1e-5
    )
    with pytest.raises(ValueError, match="feature"):
        gm.normalize_replacement(0, torch.rand(1, 7, 8, 8))
