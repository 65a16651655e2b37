"""The assembled HypLiLoc network: shapes, every variant's gradients, parameter count, precision, overfitting."""

import dataclasses

import pytest
import torch

from hypliloc.loss import PoseLoss
from hypliloc.model import ABLATIONS, MODEL_PRESETS, HypLiLoc, build_model
from hypliloc.model.fusion import GridInteraction, PointInteraction

# the tiny preset shrunk further so that every variant runs forward + backward in a fraction of a second
SMALL = dict(num_points=256, image_shape=(1, 32, 64), sa_centroids=(32, 8), sa_neighbours=(8, 8))
BEV = (1, 32, 32)


def small_model(variant: str | None = None, **extra) -> HypLiLoc:
    cfg = MODEL_PRESETS["tiny"] if variant is None else MODEL_PRESETS["tiny"].variant(variant)
    fields = {**SMALL, **extra}
    if cfg.bev_shape is not None:
        fields["bev_shape"] = BEV
    return HypLiLoc(dataclasses.replace(cfg, **fields))


def inputs(batch: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(batch, 256, 3, generator=g) * torch.tensor([30.0, 30.0, 3.0])
    return points, torch.rand(batch, 1, 32, 64, generator=g), torch.rand(batch, *BEV, generator=g)


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_paper_preset_shapes():
    """4096 points -> 64 nodes, 1x32x720 -> 23 nodes, fused graph 64 + 23 + 2 = 89 nodes x 512."""
    torch.manual_seed(0)
    model = build_model("paper").eval()
    seen = {}
    for name, head in model.heads.items():
        head.register_forward_pre_hook(lambda mod, args, name=name: seen.__setitem__(name, tuple(args[0].shape)))
    with torch.inference_mode():
        out = model(torch.randn(1, 4096, 3) * 20, torch.rand(1, 1, 32, 720))
    assert seen == {"3d": (1, 64, 512), "sph": (1, 23, 512), "fused": (1, 89, 512)}
    assert out["t"].shape == (1, 3) and out["q"].shape == (1, 3)
    assert out["t"] is out["heads"]["fused"]["t"]
    assert model.config.num_points == 4096 and model.config.image_shape == (1, 32, 720)


def test_paper_preset_parameter_count():
    """The preset takes the published code's layout, about 30 M parameters used in forward; the paper's printed
    layout adds one modal stage."""
    published = build_model("paper")
    assert published.config.fusion_layout == "published"
    assert abs(count(published) - 30.0e6) < 0.02 * 30.0e6
    cfg = published.config
    extra_stage = count(PointInteraction(cfg)) + count(GridInteraction(cfg.feature_dim))
    assert count(build_model("paper", fusion_layout="paper")) == count(published) + extra_stage
    assert abs(count(published.backbones["sph"]) - 21.28e6) < 0.01e6  # ResNet34 trunk, 1-channel conv1
    assert abs(count(published.backbones["3d"]) - 1.7e6) < 0.1e6


EXTRA_VARIANTS = {
    "paper_attention": {"attention_style": "paper"},
    "transformer_attention": {"attention_style": "transformer"},
    "paper_layout": {"fusion_layout": "paper"},
    "raw_learnable_c": {"ball_input": "raw", "learnable_curvature": True},
    "raw_learnable_c_geodesic_paper_layout": {
        "ball_input": "raw", "learnable_curvature": True, "hyperbolic": "geodesic", "fusion_layout": "paper"},
}


def _metrics_off_their_start(model: HypLiLoc, seed: int = 1) -> HypLiLoc:
    """Every learnable metric moved off its initial value by a small random matrix (std 0.05).

    A metric started at zeros makes its attention uniform, so every node the space-specific stage returns is the
    same vector (``test_zero_metric_makes_the_space_stage_return_one_node``); the modal stage's metric then meets
    identical nodes and its gradient is exactly zero by symmetry, however it is wired. Moving the metrics tests the
    wiring rather than that symmetry.
    """
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if ".metric." in name:
                p.add_(0.05 * torch.randn(p.shape, generator=g))
    return model


@pytest.mark.parametrize("variant", [*sorted(ABLATIONS), *EXTRA_VARIANTS])
def test_gradients_reach_every_parameter(variant):
    extra = EXTRA_VARIANTS
    torch.manual_seed(0)
    model = _metrics_off_their_start(small_model(variant if variant in ABLATIONS else None, **extra.get(variant, {})))
    points, image, bev = inputs(3)  # an odd batch: the L1 gradient of an output bias cannot cancel to zero
    out = model(points, image, bev)
    mods = model.config.modalities
    assert set(out["heads"]) == set(mods) | ({"fused"} if len(mods) > 1 else set())
    for head in out["heads"].values():
        assert head["t"].shape == (3, 3) and head["q"].shape == (3, 3)
    loss, _ = PoseLoss()(out, torch.randn(3, 3), torch.randn(3, 3))
    loss.backward()
    dead = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not dead


def test_zero_metric_makes_the_space_stage_return_one_node():
    """The published start (metric zeros): uniform attention in both branches of the space-specific stage, so it
    maps every node of a scan to the same vector, and the modal stage's metric gets an exactly zero first gradient
    (on any CPU kernel; a non-zero value there is rounding)."""
    torch.manual_seed(0)
    model = small_model()
    assert model.config.metric_init == "zeros"
    seen = {}
    model.blocks[0].space.register_forward_hook(lambda _, args, out: seen.update(inp=args[0], out=out))
    points, image, bev = inputs(3)
    loss, _ = PoseLoss()(model(points, image, bev), torch.randn(3, 3), torch.randn(3, 3))
    spread = lambda x: (x - x.mean(dim=1, keepdim=True)).abs().amax()  # noqa: E731
    assert spread(seen["inp"]) > 0.1
    assert spread(seen["out"]) <= 16 * torch.finfo(torch.float32).eps * seen["out"].abs().amax()
    loss.backward()
    modal_metric = model.blocks[0].modal[0].attention.metric.weight.grad
    assert modal_metric.abs().amax() <= 1e-4 * model.blocks[0].space.euclidean.metric.weight.grad.abs().amax()


@pytest.mark.parametrize("layout", ["published", "paper"])
def test_raw_ball_input_maps_the_nodes_before_the_merge_normalisation(layout):
    """ball_input="raw": every block's exp_0 gets the un-normalised merge (norms vary), "merged" gets norm 1."""
    norms = {}
    for ball_input in ("merged", "raw"):
        torch.manual_seed(0)
        model = small_model(fusion_layout=layout, ball_input=ball_input)
        seen = []
        for block in model.blocks:
            block.space.to_ball.register_forward_pre_hook(lambda _, args: seen.append(args[0].norm(dim=-1)))
        with torch.no_grad():
            model(*inputs(2)[:2])
        norms[ball_input] = seen
    assert len(norms["raw"]) == len(norms["merged"]) == 2
    for block, merged in enumerate(norms["merged"]):
        raw = norms["raw"][block]
        if block == 0 or layout == "paper":  # an l2-normalised merge feeds this block
            torch.testing.assert_close(merged, torch.ones_like(merged))
            assert raw.std() > 1e-2 and not torch.allclose(raw, torch.ones_like(raw))
        else:  # the published layout's second block: its input was never normalised, raw is the input itself
            assert merged.std() > 1e-2


def test_learnable_curvature_is_learnt_per_block():
    torch.manual_seed(0)
    model = small_model(ball_input="raw", learnable_curvature=True)
    names = [n for n, _ in model.named_parameters() if n.endswith("isp_c")]
    assert names == [f"blocks.{i}.space.to_ball.curvature.isp_c" for i in range(len(model.blocks))]
    fixed = small_model()
    assert not [n for n, _ in fixed.named_parameters() if n.endswith("isp_c")]


def _pooled_head_inputs(model: HypLiLoc, batch: int = 8) -> dict[str, torch.Tensor]:
    """The pooled vector ``(B, C)`` every head regresses from, for random scans (train mode: batch statistics)."""
    pooled = {}
    hooks = [
        head.register_forward_pre_hook(lambda _, args, name=name: pooled.__setitem__(name, args[0].mean(dim=1)))
        for name, head in model.heads.items()
    ]
    points, image, _ = inputs(batch)
    with torch.no_grad():
        model.train()(points, image)
    for hook in hooks:
        hook.remove()
    return pooled


def spread(x: torch.Tensor) -> float:
    """Root mean square deviation of the pooled vectors from their batch mean: how much the head's input varies."""
    return (x - x.mean(dim=0)).pow(2).mean().sqrt().item()


def test_tiny_fused_head_input_varies_as_much_as_the_branch_heads():
    """The regression that made the demo's fused head useless: with fusion_layout="paper" the last merge
    l2-normalises, so the fused head pools unit vectors (norm <= 1, about 1/sqrt(C) per channel) whose spread over
    scans was ~20x smaller than a branch head's input, and its rotation error did not move in 30 epochs. The tiny
    preset uses the published layout, whose last stage ends in LayerNorm + ReLU."""
    torch.manual_seed(0)
    pooled = _pooled_head_inputs(small_model())
    weakest_branch = min(spread(pooled["3d"]), spread(pooled["sph"]))
    assert spread(pooled["fused"]) > 0.5 * weakest_branch, {k: spread(v) for k, v in pooled.items()}

    torch.manual_seed(0)
    paper = _pooled_head_inputs(small_model(fusion_layout="paper"))
    assert paper["fused"].norm(dim=-1).max() <= 1 + 1e-5  # a mean of unit vectors: the mechanism, still available
    assert spread(paper["fused"]) < 0.25 * min(spread(paper["3d"]), spread(paper["sph"]))


def test_single_modality_answers_with_its_own_head():
    model = small_model("base")
    out = model(inputs(2)[0], None)
    assert set(out["heads"]) == {"3d"} and out["t"] is out["heads"]["3d"]["t"]


def test_bev_only_variant_takes_the_bev_image_as_image_or_bev():
    torch.manual_seed(0)
    model = small_model("bev").eval()
    _, _, bev = inputs(2)
    with torch.inference_mode():
        assert torch.equal(model(None, bev)["t"], model(None, None, bev)["t"])
        assert torch.equal(model(None, torch.zeros_like(bev), bev)["t"], model(None, bev)["t"])


def test_inference_mode_and_bfloat16_autocast():
    torch.manual_seed(0)
    model = small_model().eval()
    points, image, _ = inputs(2)
    with torch.inference_mode():
        ref = model(points, image)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model(points, image)
    for key in ("t", "q"):
        assert torch.isfinite(low[key]).all()
        assert torch.allclose(low[key].float(), ref[key], atol=0.1, rtol=0.1)


def test_input_errors_name_the_problem():
    model = small_model()
    points, image, _ = inputs(2)
    with pytest.raises(ValueError, match=r"points must have shape \(B, 256, 3\).*\(2, 100, 3\)"):
        model(points[:, :100], image)
    with pytest.raises(ValueError, match="uses image"):
        model(points, None)
    with pytest.raises(ValueError, match=r"image must have shape \(B, 1, 32, 64\)"):
        model(points, image[..., :40])
    with pytest.raises(ValueError, match="batch size"):
        model(points, image[:1])
    with pytest.raises(ValueError, match="points has dtype torch.float64"):
        model(points.double(), image)


def test_a_few_scans_overfit():
    """Four random scans, the tiny architecture: 200 Adam steps take the fused head's error near zero."""
    torch.manual_seed(0)
    model = small_model(sa_centroids=(64, 16), sa_neighbours=(16, 16))
    points, image, _ = inputs(4, seed=1)
    t, q = torch.randn(4, 3), torch.randn(4, 3) * 0.3
    loss_fn = PoseLoss()
    opt = torch.optim.Adam([*model.parameters(), *loss_fn.parameters()], lr=3e-3)
    with torch.inference_mode():
        before = (model.eval()(points, image)["t"] - t).abs().mean().item()
    model.train()
    for _ in range(200):
        loss, _ = loss_fn(model(points, image), t, q)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.inference_mode():
        out = model.eval()(points, image)
    t_err, q_err = (out["t"] - t).abs().mean().item(), (out["q"] - q).abs().mean().item()
    assert before > 0.3
    assert t_err < 0.05 and q_err < 0.03, (t_err, q_err)


def test_build_model_loads_pretrained_resnet_weights(tmp_path):
    from hypliloc.model.resnet import ResNet

    torch.manual_seed(0)
    cfg = MODEL_PRESETS["tiny"]
    source = ResNet(cfg.resnet_blocks, in_channels=3, width=cfg.resnet_width)
    path = tmp_path / "imagenet.pth"
    torch.save(source.state_dict(), path)
    model = build_model("tiny", pretrained=str(path))
    trunk = model.backbones["sph"].resnet
    assert torch.allclose(trunk.conv1.weight, source.conv1.weight.sum(1, keepdim=True))
    assert torch.equal(trunk.layer4[0].conv1.weight, source.layer4[0].conv1.weight)
    with pytest.raises(FileNotFoundError, match="nowhere.pth"):
        build_model("tiny", pretrained=str(tmp_path / "nowhere.pth"))
