"""Norm preservation of float32 parallel transport near the boundary (hypgeo.poincare, c = 1).

Parallel transport is an isometry: lambda_y |P_{x->y}(v)| = lambda_x |v|. For 1000 random float32 points x at each
hyperbolic radius r, a step y of hyperbolic length about 1e-3 and a random v, this prints the range of that ratio
when the transport is computed in float32 and when the same float32 inputs are transported in float64. Riemannian
Adam transports its momentum with this op at every step, so an error here compounds.

    .venv/bin/python examples/tree_embedding/transport_check.py
"""

import torch

from hypgeo import poincare


def ratio_range(r: float, dtype: torch.dtype, n: int = 1000, seed: int = 0) -> tuple[float, float]:
    g = torch.Generator().manual_seed(seed)
    dirs = torch.nn.functional.normalize(torch.randn(n, 2, generator=g, dtype=torch.float64), dim=-1)
    x = poincare.project((dirs * torch.tanh(torch.tensor(r / 2, dtype=torch.float64))).float())
    u = 1e-3 * torch.randn(n, 2, generator=g) / poincare.conformal_factor(x, keepdim=True)
    y = poincare.project(x + u)
    v = torch.randn(n, 2, generator=g)
    pv = poincare.parallel_transport(x.to(dtype), y.to(dtype), v.to(dtype)).double()
    lx, ly = poincare.conformal_factor(x.double()), poincare.conformal_factor(y.double())
    ratio = ly * pv.norm(dim=-1) / (lx * v.double().norm(dim=-1))
    return float(ratio.min()), float(ratio.max())


def main() -> None:
    print("| r | float32 transport: min ratio | max ratio | float64 transport: min | max |")
    print("|---|---|---|---|---|")
    for r in [5.0, 8.0, 10.0, 14.0, 16.0, 16.5]:
        lo32, hi32 = ratio_range(r, torch.float32)
        lo64, hi64 = ratio_range(r, torch.float64)
        print(f"| {r} | {lo32:.3g} | {hi32:.3g} | {lo64:.3g} | {hi64:.3g} |")


if __name__ == "__main__":
    main()
