"""One rule for a loaded curvature, for both holders (issue 29, item 3).

``hypgeo.PoincareBall`` and the layers' ``hypgeo.nn.Curvature`` load a state the same way
(``hypgeo._softplus_curvature``): a learnable ``c`` loads the saved value; a fixed ``c`` loads a saved value that is
its own (to float32's rounding, or the saved dtype's where coarser) and refuses another with a ``ValueError``
naming the key and both values, whatever form the state holds it in (a layer's ``c``, an ``isp_c``, the earlier
``log_c``). Old code: the ball silently took a loaded ``c`` while the layer refused it. The earlier ``c = exp(log_c)`` form is converted in one
place, ``hypgeo.nn.maps.migrate_log_c``, which the holders, hypliloc's checkpoint loader and
``examples/hypliloc/studies/hyperbolic_branch.py`` call.
"""

from __future__ import annotations

import math
import re
from collections import OrderedDict

import geoopt
import pytest
import torch

from hypgeo import PoincareBall
from hypgeo.nn import Curvature, ToPoincare
from hypgeo.nn.maps import migrate_log_c

F64 = torch.float64
HOLDERS = {"ball": PoincareBall, "layer": Curvature}


def c_of(holder) -> float:
    """The curvature a holder computes with, as a float."""
    c = holder.c if isinstance(holder, PoincareBall) else holder()
    return float(c.detach()) if isinstance(c, torch.Tensor) else c


@pytest.mark.parametrize("holder", list(HOLDERS))
@pytest.mark.parametrize("c", [1e-6, 0.05, 0.7, 2.0, 300.0])
def test_a_fixed_curvature_loads_its_own_value_and_refuses_another(holder, c):
    make = HOLDERS[holder]
    shown = f"{c:.7g}" if holder == "ball" else repr(c)  # a ball saves a float32 isp_c, a layer c in float64
    saved = make(c).state_dict()
    same = make(c)
    result = same.load_state_dict(saved)
    assert not result.missing_keys and not result.unexpected_keys
    assert c_of(same) == c  # the exact value, not one rebuilt from a float32 isp_c
    other = make(1.5 * c)
    key = next(iter(saved))
    message = rf"^{key}: .*saved with curvature c={re.escape(shown)}, this {holder} has c={re.escape(repr(1.5 * c))}"
    with pytest.raises(ValueError, match=message):
        other.load_state_dict(saved)
    assert c_of(other) == 1.5 * c  # untouched by the refused load
    with pytest.raises(ValueError, match=key):
        other.load_state_dict(saved, strict=False)  # not a key question: strict or not, a fixed c stays


@pytest.mark.parametrize("holder", list(HOLDERS))
def test_a_learnable_curvature_loads_whatever_was_saved(holder):
    make = HOLDERS[holder]
    saved = make(0.3, learnable=True)
    loaded = make(4.0, learnable=True)
    loaded.load_state_dict(saved.state_dict())
    assert c_of(loaded) == c_of(saved) == pytest.approx(0.3, rel=1e-6)
    if holder == "ball":  # a fixed ball's state is an isp_c too: a learnable ball starts from it
        loaded.load_state_dict(PoincareBall(0.9).state_dict())
        assert c_of(loaded) == pytest.approx(0.9, rel=1e-6)


def test_the_holders_apply_the_rule_to_each_others_states():
    """A layer's learnable ``isp_c`` is the ball's state: a fixed ball (or fixed layer) takes it when it holds the
    same ``c`` and refuses it otherwise; a fixed layer's ``c`` meets a fixed ball the same way."""
    learnt = Curvature(0.7, learnable=True).state_dict()
    PoincareBall(0.7).load_state_dict(learnt)
    with pytest.raises(ValueError, match=r"isp_c: .*this ball has c=0\.25"):
        PoincareBall(0.25).load_state_dict(learnt)
    Curvature(0.7).load_state_dict(learnt, strict=False)
    with pytest.raises(ValueError, match=r"isp_c: .*this layer has c=0\.25"):
        Curvature(0.25).load_state_dict(learnt, strict=False)
    with pytest.raises(ValueError, match=r"^c: .*saved with curvature c=0\.7, this ball has c=0\.25"):
        PoincareBall(0.25).load_state_dict(Curvature(0.7).state_dict(), strict=False)


def test_the_same_value_is_recognised_through_casts_and_geoopts_rounding():
    """"The same c" is float32's rounding of it (or the saved dtype's): a ball saved after ``.half()`` or
    ``.double()``, and geoopt's ball of the same ``c`` (it evaluates ``log(exp(c) - 1)`` in float32), load; geoopt's
    float32 value of a small ``c`` is another curvature (``c = 1e-4`` is held as ``1.000116e-4``) and is refused,
    naming it."""
    for cast in (torch.nn.Module.half, torch.nn.Module.double, torch.nn.Module.bfloat16):
        state = cast(PoincareBall(0.37)).state_dict()
        ball = PoincareBall(0.37)
        ball.load_state_dict(state)
        assert c_of(ball) == 0.37
    for c in (0.05, 0.3, 0.7, 1.0, 7.0, 60.0):
        ball = PoincareBall(c)
        ball.load_state_dict(geoopt.PoincareBall(c=c).state_dict())
        assert c_of(ball) == c
    theirs = geoopt.PoincareBall(c=1e-4)
    held = f"{float(theirs.c):.7g}"
    assert held == "0.0001000116"
    with pytest.raises(ValueError, match=rf"saved with curvature c={held}, .*build the ball with c={held} "):
        PoincareBall(1e-4).load_state_dict(theirs.state_dict())
    PoincareBall(float(held)).load_state_dict(theirs.state_dict())  # the value the message names loads
    # one float32 rounding step off is the same value; a relative change of 1e-5 is not
    state = PoincareBall(0.37).state_dict()
    near = {"isp_c": torch.nextafter(state["isp_c"], torch.tensor(1.0))}
    PoincareBall(0.37).load_state_dict(near)
    with pytest.raises(ValueError):
        PoincareBall(0.37).load_state_dict(PoincareBall(0.37 * (1 + 1e-5)).state_dict())


def test_a_curvature_per_row_is_compared_row_by_row():
    c = torch.tensor([[0.5], [1.0], [2.0]], dtype=F64)
    saved = PoincareBall(c).state_dict()
    ball = PoincareBall(c)
    ball.load_state_dict(saved)
    assert torch.equal(ball.c, c)
    other = c.clone()
    other[2] = 3.0
    with pytest.raises(ValueError, match=r"c=2 \(row 2 of 3\), this ball has c=3\.0"):
        PoincareBall(other).load_state_dict(saved)
    with pytest.raises(RuntimeError, match="size mismatch"):  # another shape: torch's own size check
        PoincareBall(0.5).load_state_dict(saved)


def test_refusal_in_a_model_names_the_layer_key():
    a, b = torch.nn.Sequential(ToPoincare(0.1)), torch.nn.Sequential(ToPoincare(0.2))
    with pytest.raises(ValueError, match=r"^0\.curvature\.c: .*c=0\.1.*c=0\.2"):
        b.load_state_dict(a.state_dict())
    model = torch.nn.ModuleDict({"ball": PoincareBall(0.5)})
    with pytest.raises(ValueError, match=r"^ball\.isp_c: "):
        model.load_state_dict(torch.nn.ModuleDict({"ball": PoincareBall(0.6)}).state_dict())


# ---------------------------------------------------------------------------------------- the log_c migration
def _old_state(cs: list[float], dtype=torch.float32) -> OrderedDict:
    """A state dict as the earlier form wrote it: per block a weight, then ``...curvature.log_c`` with
    ``c = exp(log_c)``."""
    state = OrderedDict()
    for i, c in enumerate(cs):
        state[f"blocks.{i}.weight"] = torch.full((2, 2), float(i))
        state[f"blocks.{i}.to_ball.curvature.log_c"] = torch.tensor(math.log(c), dtype=dtype)
    return state


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_migrate_log_c_converts_an_old_state_in_place(dtype):
    cs = [1e-3, 0.1, 2.0, 80.0]
    state = _old_state(cs, dtype)
    state._metadata = {"": {"version": 1}}
    written = migrate_log_c(state)
    assert written == [f"blocks.{i}.to_ball.curvature.isp_c" for i in range(len(cs))]
    assert list(state) == [k for i in range(len(cs)) for k in (f"blocks.{i}.weight", written[i])]  # order kept
    assert state._metadata == {"": {"version": 1}}
    for key, c in zip(written, cs):
        assert state[key].dtype == dtype
        softplus = float(torch.nn.functional.softplus(state[key].double()))
        exp = float(torch.exp(torch.tensor(math.log(c), dtype=dtype).double()))
        assert softplus == pytest.approx(exp, rel=1e-14 if dtype == F64 else 3e-6)
    assert migrate_log_c(state) == []  # nothing left to convert


def test_migrate_log_c_keeps_to_its_prefix_and_leaves_a_state_of_both_forms():
    state = _old_state([0.5, 0.6])
    assert migrate_log_c(state, prefix="blocks.1.") == ["blocks.1.to_ball.curvature.isp_c"]
    assert "blocks.0.to_ball.curvature.log_c" in state
    both = OrderedDict(log_c=torch.tensor(0.0), isp_c=torch.tensor(0.3))
    assert migrate_log_c(both) == [] and list(both) == ["log_c", "isp_c"]
    assert migrate_log_c(OrderedDict(blog_c=torch.tensor(0.0))) == []  # a name ending in log_c is not log_c


def test_both_holders_load_an_old_state_by_the_one_rule():
    """The earlier form loads into a learnable layer and a learnable ball (strictly), into a fixed one of the same
    ``c``, and is refused by a fixed one of another ``c``."""
    old = OrderedDict(log_c=torch.tensor(math.log(0.37), dtype=F64))
    layer, ball = Curvature(1.0, learnable=True), PoincareBall(1.0, learnable=True)
    for holder in (layer, ball):
        result = holder.load_state_dict(OrderedDict(old))
        assert not result.missing_keys and not result.unexpected_keys
        assert c_of(holder) == pytest.approx(0.37, rel=1e-6)
    PoincareBall(0.37).load_state_dict(OrderedDict(old))
    Curvature(0.37).load_state_dict(OrderedDict(old), strict=False)
    for holder in (PoincareBall(0.4), Curvature(0.4)):
        with pytest.raises(ValueError, match=r"isp_c: .*c=0\.37"):
            holder.load_state_dict(OrderedDict(old), strict=False)
    # a model of layers: every block converts under its own prefix
    model = torch.nn.ModuleDict({"a": ToPoincare(1.0, learnable_c=True), "b": ToPoincare(1.0, learnable_c=True)})
    model.load_state_dict({"a.curvature.log_c": torch.tensor(math.log(0.2)), "b.curvature.log_c": torch.tensor(0.0)})
    assert float(model["a"].c) == pytest.approx(0.2, rel=1e-6) and float(model["b"].c) == pytest.approx(1.0, rel=1e-6)
