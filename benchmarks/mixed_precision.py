"""hypgeo's layers and ops under ``torch.autocast("cpu", dtype=torch.bfloat16)``, beside geoopt's ops, and on
points stored in bfloat16 / float16 themselves.

Three tables, printed as markdown (``--docs docs/numerics.md`` also writes them between the markers
``<!-- mixed-precision:begin -->`` and ``<!-- mixed-precision:end -->``):

1. Autocast: float32 points at hyperbolic radii uniform in ``[0, R]`` (a quarter of the rows exactly at ``R``,
   c = 1), each op or layer run under bfloat16 autocast. ``err@15``: the largest error against the same layer in
   float64 on the same inputs (no autocast) for R = 15, in the tangent space at the origin,
   ``|log0 y - log0 y64| / max(|log0 y64|, 1)`` (logits: ``|y - y64| / max(|y64|, 1)``), in units of the bfloat16
   epsilon ``2^-7``, beside the same error of the layer in float32 without autocast (what float32 itself costs).
   ``nonfinite@16``: the number of NaN/Inf values in the output and in the gradients (of
   ``sum(log0 y)`` with respect to the input and every parameter) for R = 16. ``out``: the output dtype.
   ``16-bit products``: whether a bfloat16 matrix product ran (seen by a dispatch mode).
2. The same ops in geoopt (``geoopt.manifolds.stereographic.math``, k = -1) under the same autocast.
3. Points stored in the 16-bit dtype itself (layer converted with ``.to(dtype)``, no autocast), radii up to the
   dtype's own boundary radius ``ln((2 - eps)/eps)`` (5.5 for bfloat16, 7.6 for float16): largest tangent error
   against the float64 layer with the same rounded weights, its outputs capped at that radius (as the 16-bit
   layer's are by design), in units of that dtype's epsilon; beside it the rounding floor, the error of the float64
   result merely rounded to the dtype (a point at radius r in a format of epsilon e is only resolved to about
   e^r e/2 of hyperbolic distance, so far outputs cannot do better); and non-finite values.

Usage::

    python -m benchmarks.mixed_precision [--rows N] [--seed S] [--docs docs/numerics.md]
"""

from __future__ import annotations

import argparse
import copy
import math
import platform
from pathlib import Path
from typing import Callable

import geoopt
import geoopt.manifolds.stereographic.math as gm
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from hypgeo import poincare
from hypgeo.nn import (
    HyperbolicAttention,
    HypMLR,
    MobiusLinear,
    PoincareBatchNorm,
    PoincareFeedForward,
    PoincareLayerNorm,
    PoincareLinear,
    PoincareMultiheadAttention,
    PoincareResidual,
    PoincareTransformer,
)

from benchmarks import doc_markers  # the tables written into a docs file

BF16_EPS = torch.finfo(torch.bfloat16).eps
D, N = 16, 8


def points(rows: int, max_r: float, seed: int, dtype=torch.float32) -> torch.Tensor:
    """``(rows // N, N, D)`` points at radii uniform in ``[0, max_r]``, a quarter exactly at ``max_r``, in ``dtype``
    (rounded, then moved inside the dtype's boundary by ``poincare.project``)."""
    g = torch.Generator().manual_seed(seed)
    shape = (rows // N, N, D)
    r = torch.rand(*shape[:-1], 1, generator=g, dtype=torch.float64) * max_r
    r = torch.where(torch.rand(r.shape, generator=g, dtype=torch.float64) < 0.25, max_r, r)
    u = torch.randn(shape, generator=g, dtype=torch.float64)
    x = torch.tanh(r / 2) * u / u.norm(dim=-1, keepdim=True)
    return poincare.project(x.to(dtype))


class _Products(TorchDispatchMode):
    """Records whether a matrix product ran with 16-bit operands."""

    def __init__(self):
        super().__init__()
        self.low = False

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func.overloadpacket.__name__ in ("mm", "bmm", "addmm", "baddbmm"):
            self.low |= any(isinstance(a, torch.Tensor) and a.dtype in (torch.bfloat16, torch.float16) for a in args)
        return func(*args, **(kwargs or {}))


class _Residual(torch.nn.Module):
    def __init__(self, mode):
        super().__init__()
        self.res = PoincareResidual(mode)

    def forward(self, x):
        # a sublayer output within radius 1.5 (two radius-15 points would sum beyond the float32 boundary)
        return self.res(x, poincare.mobius_scalar_mul(0.1, x.flip(-2)))


def hypgeo_cases() -> dict[str, tuple[Callable[[], torch.nn.Module], bool]]:
    """name -> (factory, returns logits)."""
    return {
        "MobiusLinear": (lambda: MobiusLinear(D, D), False),
        "HypMLR": (lambda: HypMLR(D, 10), True),
        "PoincareLinear": (lambda: PoincareLinear(D, D), False),
        "HyperbolicAttention": (lambda: HyperbolicAttention(D, 4), False),
        "PoincareMultiheadAttention": (lambda: PoincareMultiheadAttention(D, 4), False),
        "PoincareFeedForward": (lambda: PoincareFeedForward(D, 2 * D), False),
        "PoincareLayerNorm": (lambda: PoincareLayerNorm(D), False),
        "PoincareBatchNorm (train)": (lambda: PoincareBatchNorm(D), False),
        "PoincareResidual add": (lambda: _Residual("add"), False),
        "PoincareResidual midpoint": (lambda: _Residual("midpoint"), False),
        "PoincareTransformer (2 layers)": (lambda: PoincareTransformer(D, 2, 4, ffn_dim=2 * D), False),
    }


def _ops(lib: str) -> dict[str, Callable]:
    """The ops both libraries have, as functions of a point batch ``x: (B, N, D)`` and a weight ``w: (D, D)``."""
    k = torch.tensor(-1.0)
    if lib == "hypgeo":
        return {
            "mobius_matvec": lambda x, w: poincare.mobius_matvec(w, x),
            "mobius_add": lambda x, w: poincare.mobius_add(x, poincare.mobius_scalar_mul(0.1, x.flip(-2))),
            "attention_midpoint": lambda x, w: poincare.attention_midpoint(x, torch.softmax(x @ x.mT, -1)),
            "attention_midpoint, bf16 numerator (not used)": _bf16_numerator_midpoint,
            "expmap0(logmap0)": lambda x, w: poincare.expmap0(poincare.logmap0(x)),
            "Mobius linear (matvec, bias)": lambda x, w: poincare.mobius_add(
                poincare.mobius_matvec(w, x), poincare.expmap0(w[0] * 0.1)
            ),
        }
    return {
        "mobius_matvec": lambda x, w: gm.mobius_matvec(w, x, k=k),
        "mobius_add": lambda x, w: gm.mobius_add(x, gm.mobius_scalar_mul(torch.tensor(0.1), x.flip(-2), k=k), k=k),
        "attention_midpoint": lambda x, w: gm.weighted_midpoint(
            x.unsqueeze(-3), torch.softmax(x @ x.mT, -1), k=k, reducedim=[-2]
        ),
        "expmap0(logmap0)": lambda x, w: gm.expmap0(gm.logmap0(x, k=k), k=k),
        "Mobius linear (matvec, bias)": lambda x, w: gm.project(
            gm.mobius_add(gm.mobius_matvec(w, x, k=k), gm.expmap0(w[0] * 0.1, k=k), k=k), k=k
        ),
    }


def _bf16_numerator_midpoint(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    r"""``attention_midpoint``'s formula (c = 1) with its numerator product in bfloat16 (as autocast would run
    it): what hypgeo avoids by running that product in float32 under autocast. From public ops:
    :math:`m_j = \tfrac12 \otimes z_j`, :math:`z_j = (W(\lambda \circ X))_j / (W(\lambda - 1))_j` with the
    conformal factors :math:`\lambda` from ``poincare.conformal_factor`` in float64 (of the float64 copy of
    ``x``), the numerator a bfloat16 product of float32-rounded factors, the denominator a float64 product, and
    ``poincare.mobius_scalar_mul(0.5, z)``. ``x: (B, N, D)`` -> ``(B, N, D)``."""
    weights = torch.softmax(x @ x.mT, -1).float()
    lam = poincare.conformal_factor(x.double(), keepdim=True)  # (B, N, 1) float64
    num = (weights.bfloat16() @ (x * lam.float()).bfloat16()).float()
    den = weights.double() @ (lam - 1.0)  # (B, N, 1) float64, at least 1: a row of weights sums to 1, lambda >= 2
    return poincare.mobius_scalar_mul(0.5, num * (1.0 / den).to(x.dtype))  # z formed as attention_midpoint forms it


def boundary_radius(dtype: torch.dtype) -> float:
    """Hyperbolic distance from the origin of a point on the default boundary of ``dtype`` at c = 1,
    ``2 artanh(1 - eps) = ln((2 - eps)/eps)`` (eps: the spacing of the floats of ``dtype`` above 1): 5.54 for
    bfloat16, 7.62 for float16. The boundary is hypgeo's (``poincare.project`` caps the rescaled norm at
    ``1 - eps``; tests/benchmarks/test_public_imports.py checks this radius against it)."""
    eps = torch.finfo(dtype).eps
    return math.log((2.0 - eps) / eps)


def _error(y: torch.Tensor, ref: torch.Tensor, logits: bool) -> float:
    y, ref = y.double(), ref.double()
    if logits:
        return float(((y - ref).abs() / ref.abs().clamp_min(1.0)).max().detach())
    ty, tr = poincare.logmap0(y.detach()), poincare.logmap0(ref.detach())
    return float(((ty - tr).norm(dim=-1) / tr.norm(dim=-1).clamp_min(1.0)).max())


def _nonfinite(fn, params, x: torch.Tensor, logits: bool) -> tuple[int, torch.dtype, bool]:
    """Non-finite values in the output and the gradients of ``fn(x)`` under autocast; the output dtype; whether a
    16-bit product ran."""
    x = x.clone().requires_grad_()
    seen = _Products()
    with torch.autocast("cpu", dtype=torch.bfloat16), seen:
        y = fn(x)
    scalar = y.float().sum() if logits else poincare.logmap0(y.float()).sum()
    grads = torch.autograd.grad(scalar, [x, *params], allow_unused=True)
    bad = int((~torch.isfinite(y)).sum()) + sum(int((~torch.isfinite(g)).sum()) for g in grads if g is not None)
    return bad, y.dtype, seen.low


def autocast_rows(rows: int, seed: int) -> list[dict]:
    out = []
    x15, x16 = points(rows, 15.0, seed), points(rows, 16.0, seed + 1)
    for name, (make, logits) in hypgeo_cases().items():
        torch.manual_seed(seed)
        layer = make()
        ref = copy.deepcopy(layer).double()(x15.double())
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = copy.deepcopy(layer)(x15)
        f32 = _error(copy.deepcopy(layer)(x15), ref, logits) / BF16_EPS
        bad, dtype, low = _nonfinite(layer, list(layer.parameters()), x16, logits)
        out.append({"name": name, "lib": "hypgeo", "err": _error(y, ref, logits) / BF16_EPS, "f32": f32, "bad": bad,
                    "dtype": dtype, "low": low})
    torch.manual_seed(seed)
    w = 0.9 * torch.linalg.qr(torch.randn(D, D))[0]  # |Wx| <= 0.9|x|: outputs inside the float32 range
    for lib in ("hypgeo", "geoopt"):
        for name, fn in _ops(lib).items():
            ref = _ops("hypgeo")[name](x15.double(), w.double())
            with torch.autocast("cpu", dtype=torch.bfloat16):
                y = fn(x15, w)
            f32 = _error(fn(x15, w), ref, False) / BF16_EPS
            bad, dtype, low = _nonfinite(lambda x: fn(x, w), [], x16, False)
            out.append({"name": name, "lib": lib, "err": _error(y, ref, False) / BF16_EPS, "f32": f32, "bad": bad,
                        "dtype": dtype, "low": low})
    return out


def storage_rows(rows: int, seed: int) -> list[dict]:
    out = []
    for dtype in (torch.bfloat16, torch.float16):
        eps = torch.finfo(dtype).eps
        top = boundary_radius(dtype)
        x = points(rows, top, seed, dtype)
        for name, (make, logits) in hypgeo_cases().items():
            torch.manual_seed(seed)
            layer = make()
            low = copy.deepcopy(layer).to(dtype)
            ref = copy.deepcopy(low).double()(x.double())  # the same (rounded) weights, in float64
            if not logits:  # a result beyond the dtype's boundary radius is capped there by design
                ref = poincare.project(ref, max_radius=top)
            xx = x.clone().requires_grad_()
            y = low(xx)
            scalar = y.float().sum() if logits else poincare.logmap0(y).float().sum()
            grads = torch.autograd.grad(scalar, [xx, *low.parameters()], allow_unused=True)
            bad = int((~torch.isfinite(y)).sum()) + sum(int((~torch.isfinite(g)).sum()) for g in grads if g is not None)
            floor = _error(ref.to(dtype) if logits else poincare.project(ref.to(dtype)), ref, logits) / eps
            out.append({"name": name, "dtype": dtype, "radius": top, "err": _error(y, ref, logits) / eps,
                        "floor": floor, "bad": bad})
    return out


def markdown(auto: list[dict], stored: list[dict], args) -> str:
    head = (f"`python -m benchmarks.mixed_precision --rows {args.rows} --seed {args.seed}`; torch {torch.__version__}, "
            f"geoopt {geoopt.__version__}, {platform.machine()}, width {D}, {args.rows} points. Errors in units of "
            f"the 16-bit dtype's epsilon (bfloat16 `2^-7`, float16 `2^-10`), largest over the points.")
    lines = [head, "", "bfloat16 autocast, float32 points (hypgeo layers, then the ops of both libraries):", "",
             "| layer / op | library | err@15 autocast (bf16 eps) | err@15 float32, no autocast | nonfinite@16 (fwd + bwd) "
             "| output dtype | 16-bit products |",
             "|---|---|---|---|---|---|---|"]
    for r in auto:
        lines.append(f"| {r['name']} | {r['lib']} | {r['err']:.2f} | {r['f32']:.2f} | {r['bad']} | {str(r['dtype'])[6:]} | "
                     f"{'yes' if r['low'] else 'no'} |")
    lines += ["", "Points stored in the 16-bit dtype (no autocast), radii up to the dtype's own boundary radius:", "",
              "| layer | dtype | radius | err (eps of the dtype) | rounding floor | nonfinite (fwd + bwd) |",
              "|---|---|---|---|---|---|"]
    for r in stored:
        lines.append(f"| {r['name']} | {str(r['dtype'])[6:]} | {r['radius']:.2f} | {r['err']:.2f} | {r['floor']:.2f} "
                     f"| {r['bad']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rows", type=int, default=2048, help="points per input (a multiple of 8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--docs", type=Path, default=None, help="write the tables into this file between the markers")
    args = p.parse_args(argv)
    if args.rows < N or args.rows % N:
        p.error(f"--rows must be a positive multiple of {N}, got {args.rows}")
    torch.set_num_threads(1)
    text = markdown(autocast_rows(args.rows, args.seed), storage_rows(args.rows, args.seed), args)
    print(text)
    if args.docs is not None:
        doc_markers.write_between_markers(args.docs, "mixed-precision", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
