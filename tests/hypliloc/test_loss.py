"""PoseLoss: the paper's loss equation with learnable lambda / gamma, over every head present."""

import math

import pytest
import torch

from hypliloc.loss import PoseLoss


def head(t, q):
    return {"t": torch.tensor(t, dtype=torch.float32), "q": torch.tensor(q, dtype=torch.float32)}


def test_loss_equation_by_hand():
    t_star, q_star = torch.zeros(2, 3), torch.zeros(2, 3)
    out = {
        "heads": {
            "3d": head([[1, 2, 3], [0, 0, 0]], [[0.1, 0, 0], [0, 0, 0]]),  # L1 means: 1.0, 0.1/6
            "sph": head([[0, 0, 6], [0, 0, 0]], [[0, 0, 0], [0, 0, 0.3]]),  # 1.0, 0.05
            "fused": head([[-3, 0, 0], [0, 0, 0]], [[0, 0, 0], [0, 0, 0]]),  # 0.5, 0
        }
    }
    loss_fn = PoseLoss(sx_init=0.5, sq_init=-2.0)
    loss, logs = loss_fn(out, t_star, q_star)
    t_sum = 1.0 + 1.0 + 0.5
    q_sum = 0.1 / 6 + 0.05 + 0.0
    want = t_sum * math.exp(-0.5) + 0.5 + q_sum * math.exp(2.0) - 2.0
    assert loss.item() == pytest.approx(want, rel=1e-6)
    assert logs["loss"] == pytest.approx(want, rel=1e-6)
    assert logs["t_l1/sph"] == pytest.approx(1.0) and logs["q_l1/3d"] == pytest.approx(0.1 / 6)
    assert logs["sx"] == 0.5 and logs["sq"] == -2.0
    assert all(isinstance(v, float) for v in logs.values())
    loss.backward()
    # dL/dlambda = 1 - t_sum e^{-lambda}; dL/dgamma = 1 - q_sum e^{-gamma}
    assert loss_fn.sx.grad.item() == pytest.approx(1 - t_sum * math.exp(-0.5), rel=1e-5)
    assert loss_fn.sq.grad.item() == pytest.approx(1 - q_sum * math.exp(2.0), rel=1e-5)


def test_defaults_and_single_head():
    loss_fn = PoseLoss()
    assert loss_fn.sx.item() == 0.0 and loss_fn.sq.item() == -3.0
    t = torch.randn(4, 3, requires_grad=True)
    q = torch.randn(4, 3, requires_grad=True)
    tt, qq = torch.randn(4, 3), torch.randn(4, 3)
    loss, logs = loss_fn({"t": t, "q": q, "heads": {"3d": {"t": t, "q": q}}}, tt, qq)
    want = (t - tt).abs().mean() + 0.0 + (q - qq).abs().mean() * math.exp(3.0) - 3.0
    assert torch.allclose(loss, want)
    assert set(logs) == {"loss", "sx", "sq", "t_l1/3d", "q_l1/3d"}
    loss.backward()
    assert t.grad is not None and q.grad is not None


def test_bfloat16_predictions_are_accumulated_in_float32():
    t = torch.randn(3, 3).bfloat16()
    loss, _ = PoseLoss()({"heads": {"fused": {"t": t, "q": t}}}, torch.zeros(3, 3), torch.zeros(3, 3))
    assert loss.dtype == torch.float32


@pytest.mark.parametrize(
    "output,t_shape,match",
    [
        ({}, (2, 3), "heads"),
        ({"heads": {}}, (2, 3), "heads"),
        ({"heads": {"3d": {"t": torch.zeros(2, 3), "q": torch.zeros(2, 3)}}}, (2, 4), r"t_target .*\(2, 4\)"),
        ({"heads": {"3d": {"t": torch.zeros(3, 3), "q": torch.zeros(3, 3)}}}, (2, 3), "head '3d'"),
    ],
)
def test_errors(output, t_shape, match):
    with pytest.raises(ValueError, match=match):
        PoseLoss()(output, torch.zeros(t_shape), torch.zeros(2, 3))


def test_antipodal_log_is_the_same_rotation():
    from hypliloc.data.poses import qexp, quaternion_to_matrix
    from hypliloc.loss import antipodal_log

    u = torch.tensor([[0.0, 0.0, 1.5], [0.3, -0.2, 0.9], [1e-3, 0.0, 0.0]], dtype=torch.float64)
    alt = antipodal_log(u)
    torch.testing.assert_close(alt.norm(dim=-1), math.pi - u.norm(dim=-1))
    for a, b in zip(u.numpy(), alt.numpy()):
        assert abs(quaternion_to_matrix(qexp(a)) - quaternion_to_matrix(qexp(b))).max() < 1e-12
    torch.testing.assert_close(antipodal_log(torch.zeros(1, 3)), torch.zeros(1, 3))


def test_antipodal_loss_removes_the_half_turn_cut():
    # Headings of +179 and -179 deg about z: targets +-(pi/2 - 1 deg / 2) on z, 2 deg apart as rotations.
    half = math.radians(179) / 2
    target = torch.tensor([[0.0, 0.0, -half]])
    pred = torch.tensor([[0.0, 0.0, half]])  # the other side of the cut
    out = {"heads": {"fused": {"t": torch.zeros(1, 3), "q": pred}}}
    plain, logs = PoseLoss(sq_init=0.0)(out, torch.zeros(1, 3), target)
    near, logs_near = PoseLoss(sq_init=0.0, antipodal=True)(out, torch.zeros(1, 3), target)
    assert logs["q_l1/fused"] == pytest.approx(2 * half / 3, rel=1e-6)
    assert logs_near["q_l1/fused"] == pytest.approx((math.pi - 2 * half) / 3, rel=1e-5)
    # Away from the cut both losses agree.
    out["heads"]["fused"]["q"] = torch.tensor([[0.0, 0.1, 0.2]])
    a, _ = PoseLoss()(out, torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 0.3]]))
    b, _ = PoseLoss(antipodal=True)(out, torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 0.3]]))
    assert a.item() == pytest.approx(b.item())
