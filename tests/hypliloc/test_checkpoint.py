"""hypliloc.checkpoint: atomic writes, weights_only loading, RNG round trip, clear errors."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from hypliloc import checkpoint as C


def test_save_load_roundtrip_weights_only(tmp_path):
    state = {"format": C.FORMAT, "epoch": 3, "model": {"w": torch.arange(4.0)}, "config": {"lr": 1e-3, "x": [1, 2]}}
    path = C.atomic_save(state, tmp_path / "sub" / "last.pt")
    back = C.load_checkpoint(path)
    assert back["epoch"] == 3 and back["config"] == {"lr": 1e-3, "x": [1, 2]}
    assert torch.equal(back["model"]["w"], torch.arange(4.0))
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["last.pt"]  # no temporary left behind


def test_replace_is_atomic_on_failure(tmp_path):
    path = tmp_path / "last.pt"
    C.atomic_save({"format": C.FORMAT, "epoch": 1}, path)

    class Unsaveable:
        def __reduce__(self):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        C.atomic_save({"format": C.FORMAT, "epoch": 2, "bad": Unsaveable()}, path)
    assert C.load_checkpoint(path)["epoch"] == 1  # the old file is intact
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


class _Custom:
    pass


def test_load_rejects_pickled_objects_and_foreign_files(tmp_path):
    torch.save({"format": C.FORMAT, "obj": _Custom()}, tmp_path / "evil.pt")
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        C.load_checkpoint(tmp_path / "evil.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a hypliloc checkpoint"):
        C.load_checkpoint(tmp_path / "foreign.pt")
    (tmp_path / "torn.pt").write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(ValueError, match="torn.pt"):
        C.load_checkpoint(tmp_path / "torn.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        C.load_checkpoint(tmp_path / "missing.pt")


def test_rng_state_roundtrip_through_a_weights_only_file(tmp_path):
    torch.manual_seed(1), np.random.seed(2), random.seed(3)
    np.random.normal()  # leaves a cached gaussian in numpy's state
    C.atomic_save({"format": C.FORMAT, "rng": C.rng_state()}, tmp_path / "r.pt")
    expected = (torch.rand(3), np.random.normal(size=3), np.random.rand(), random.random())
    torch.manual_seed(9), np.random.seed(9), random.seed(9)
    C.set_rng_state(C.load_checkpoint(tmp_path / "r.pt")["rng"])
    got = (torch.rand(3), np.random.normal(size=3), np.random.rand(), random.random())
    assert torch.equal(expected[0], got[0])
    np.testing.assert_array_equal(expected[1], got[1])
    assert expected[2:] == got[2:]


def _earlier_curvature_form(model: torch.nn.Module, optimizer: torch.optim.Optimizer) -> tuple[dict, dict]:
    """``(model state, optimizer state)`` as a run of the earlier ``c = exp(log_c)`` form would have saved this
    run's state: every ``...isp_c`` as ``...log_c`` of the same ``c``, its moments those of the ``log c`` gradient
    (``g_log = g_isp / s``, ``s = sigmoid(isp) / softplus(isp)``)."""
    import copy

    model_state, opt_state = {}, copy.deepcopy(optimizer.state_dict())
    for name, value in model.state_dict().items():
        if name.endswith("isp_c"):
            value = torch.log(torch.nn.functional.softplus(value.double())).to(value.dtype)
            name = name[: -len("isp_c")] + "log_c"
        model_state[name] = value
    curvatures = {id(p) for n, p in model.named_parameters() if n.endswith("isp_c")}
    for i, param in enumerate(optimizer.param_groups[0]["params"]):  # each parameter once, however many keys
        if id(param) in curvatures:
            isp = param.detach().double()
            s = (torch.sigmoid(isp) / torch.nn.functional.softplus(isp)).item()
            opt_state["state"][i]["exp_avg"] = opt_state["state"][i]["exp_avg"] / s
            opt_state["state"][i]["exp_avg_sq"] = opt_state["state"][i]["exp_avg_sq"] / (s * s)
    return model_state, opt_state


def test_resume_from_the_earlier_curvature_form_continues_the_run():
    """A resumable checkpoint of the earlier learnable-curvature form (``log_c`` and the optimiser moments of its
    gradient) resumes into the softplus form and takes the step the uninterrupted run takes, curvature included."""
    from hypgeo.nn import DualSpaceAttention

    x = torch.randn(3, 5, 8, generator=torch.Generator().manual_seed(1))

    def build():
        torch.manual_seed(0)
        model = DualSpaceAttention(8, 2, 1.0, hyperbolic="geodesic", learnable_c=True)
        optimizer = torch.optim.Adam(model.parameters(), lr=0.05)
        return model, optimizer, torch.optim.lr_scheduler.LambdaLR(optimizer, lambda epoch: 1.0)

    def step(model, optimizer):
        optimizer.zero_grad()
        model(x).square().mean().backward()
        optimizer.step()

    model, optimizer, scheduler = build()
    for _ in range(4):
        step(model, optimizer)
    model_state, opt_state = _earlier_curvature_form(model, optimizer)
    assert any(k.endswith("log_c") for k in model_state) and not any(k.endswith("isp_c") for k in model_state)
    state = {"model": model_state, "loss": {}, "optimizer": opt_state, "scheduler": scheduler.state_dict(),
             "epoch": 1, "step": 4, "best": {}, "rng": C.rng_state()}
    resumed, resumed_opt, resumed_sched = build()
    C.restore_training_state(state, model=resumed, loss=torch.nn.Module(), optimizer=resumed_opt,
                             scheduler=resumed_sched)
    step(model, optimizer)
    step(resumed, resumed_opt)
    curvatures = [n for n, _ in model.named_parameters() if n.endswith("isp_c")]
    assert curvatures
    for name, p in model.named_parameters():
        torch.testing.assert_close(resumed.get_parameter(name), p, rtol=1e-6, atol=1e-7, msg=name)
    assert float(torch.nn.functional.softplus(model.get_parameter(curvatures[0]))) != pytest.approx(1.0, rel=1e-3)
