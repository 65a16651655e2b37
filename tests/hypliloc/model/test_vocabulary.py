"""HypLiLoc's configuration keeps the paper's names (attention_style "paper" / "published", hyperbolic "paper") and
translates them to hypgeo.nn's, which name the computation; saved configurations and checkpoints (including the
earlier ``c = exp(log_c)`` form of a learnable curvature) keep loading and computing the same."""

import dataclasses
import json
import math

import pytest
import torch

from hypgeo.nn import ATTENTION_STYLES, HYPERBOLIC_BRANCHES, AttentionStyle, DualSpaceAttention, GraphAttention
from hypgeo.nn.attention import _MultiHeadNodeAttention
from hypliloc.checkpoint import FORMAT, load_checkpoint
from hypliloc.evaluate import model_from_checkpoint
from hypliloc.model import MODEL_PRESETS, HypLiLoc
from hypliloc.model.config import ATTENTION_STYLE_PRESETS, HYPERBOLIC_FORMS, ModelConfig

SMALL = dict(num_points=256, image_shape=(1, 32, 64), sa_centroids=(32, 8), sa_neighbours=(8, 8))


def _inputs(batch=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    points = torch.randn(batch, 256, 3, generator=g) * torch.tensor([30.0, 30.0, 3.0])
    return points, torch.rand(batch, 1, 32, 64, generator=g)


def test_every_configuration_value_names_a_hypgeo_preset():
    assert set(ATTENTION_STYLE_PRESETS.values()) <= set(ATTENTION_STYLES)
    assert set(HYPERBOLIC_FORMS.values()) <= set(HYPERBOLIC_BRANCHES)
    # what each of the paper's names means (Sec. 3.2 / 3.4 as printed, the published code's LayerNorm + ReLU)
    assert ATTENTION_STYLES[ATTENTION_STYLE_PRESETS["paper"]] == AttentionStyle()
    assert ATTENTION_STYLES[ATTENTION_STYLE_PRESETS["published"]] == AttentionStyle(layer_norm=True, relu=True)
    assert HYPERBOLIC_FORMS["paper"] == "ball_coordinates" and HYPERBOLIC_FORMS["geodesic"] == "geodesic"
    with pytest.raises(ValueError, match=r"attention_style = 'layernorm_relu'.*\['paper', 'published', 'transformer'\]"):
        dataclasses.replace(MODEL_PRESETS["tiny"], attention_style="layernorm_relu")
    with pytest.raises(ValueError, match=r"hyperbolic = 'ball_coordinates'.*\('paper', 'geodesic'\)"):
        dataclasses.replace(MODEL_PRESETS["tiny"], hyperbolic="ball_coordinates")


@pytest.mark.parametrize("style", sorted(ATTENTION_STYLE_PRESETS))
@pytest.mark.parametrize("hyperbolic", sorted(HYPERBOLIC_FORMS))
def test_a_saved_configuration_builds_the_layers_its_names_mean(style, hyperbolic):
    saved = json.loads(json.dumps(dataclasses.replace(
        MODEL_PRESETS["tiny"], **SMALL, attention_style=style, hyperbolic=hyperbolic).to_dict()))
    assert saved["attention_style"] == style and saved["hyperbolic"] == hyperbolic  # the file keeps the paper's names
    model = HypLiLoc(ModelConfig(**saved))
    attention = [m for m in model.modules() if isinstance(m, _MultiHeadNodeAttention)]
    assert any(isinstance(m, GraphAttention) for m in attention)  # the SAGA layers' GA as well as the fusion's
    assert {m.style for m in attention} == {ATTENTION_STYLES[ATTENTION_STYLE_PRESETS[style]]}
    spaces = [m for m in model.modules() if isinstance(m, DualSpaceAttention)]
    assert spaces and {m.hyperbolic_mode for m in spaces} == {HYPERBOLIC_FORMS[hyperbolic]}


def test_a_checkpoint_of_the_earlier_curvature_form_loads_and_computes_the_same(tmp_path):
    """A learnable-curvature checkpoint written when c was ``exp(log_c)`` (the keys ``...curvature.log_c``, one per
    sub-layer of each block) builds the network through ``model_from_checkpoint`` and predicts what the network it
    was saved from predicts, at the same curvatures."""
    overrides = {**SMALL, "hyperbolic": "geodesic", "ball_input": "raw", "learnable_curvature": True}
    torch.manual_seed(0)
    trained = HypLiLoc(dataclasses.replace(MODEL_PRESETS["tiny"], **overrides)).eval()
    with torch.no_grad():  # curvatures moved away from their start, a different one per block
        for i, block in enumerate(trained.blocks):
            block.space.to_ball.curvature.isp_c.add_(0.4 * (i + 1))
    old_state = {}
    for key, value in trained.state_dict().items():
        if key.endswith("curvature.isp_c"):  # what the earlier form stored for this c
            key, value = key[: -len("isp_c")] + "log_c", torch.log(torch.nn.functional.softplus(value.double())).float()
        old_state[key] = value
    assert sum(k.endswith("curvature.log_c") for k in old_state) == 3 * len(trained.blocks)
    path = tmp_path / "best.pt"
    config = {"model": "tiny", "model_overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()}}
    torch.save({"format": FORMAT, "config": config, "model": old_state}, path)
    model = model_from_checkpoint(load_checkpoint(path)).eval()
    for ours, theirs in zip(model.blocks, trained.blocks):
        c, c_saved = float(ours.space.c.detach()), float(theirs.space.c.detach())
        assert c == pytest.approx(c_saved, rel=1e-6) and c != pytest.approx(0.1, rel=1e-3)
        assert all(math.isclose(float(m.curvature().detach()), c) for m in (ours.space.hyperbolic, ours.space.from_ball))
    points, image = _inputs()
    with torch.no_grad():
        ref, out = trained(points, image), model(points, image)
    for name in ("t", "q"):
        torch.testing.assert_close(out[name], ref[name], rtol=1e-4, atol=1e-5)
