r"""Normalisation on the Poincare ball: Riemannian batch norm and a per-token layer norm.

``PoincareBatchNorm`` follows Lou, Katsman, Jiang, Belongie, Lim, De Sa, "Differentiating through the Frechet
mean", ICML 2020 (their Riemannian batch normalisation, Algorithm 2), with the gyromidpoint as the batch mean.
``PoincareLayerNorm`` is ``LayerNorm`` in the tangent space at the origin. Both take points ``(..., D)`` and an
optional ``mask`` shaped like the points without their last axis (``(B, N)`` for node sets, True for real
tokens); padded rows output the origin and never change the outputs of real ones.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from hypgeo import poincare
from hypgeo.nn._checks import check_rows_mask, check_width, flag, positive_int, positive_number, zero_padded_rows
from hypgeo.nn.maps import Curvature

__all__ = ["PoincareBatchNorm", "PoincareLayerNorm"]


class PoincareBatchNorm(nn.Module):
    r"""Riemannian batch normalisation on the ball (Lou et al., ICML 2020, Algorithm 2), gyromidpoint mean.

    Over the (real) rows :math:`x_i` of a batch, in training:

    .. math:: \mu = \mathrm{mid}_c(\{x_i\}) \;(\text{poincare.weighted_midpoint}), \qquad
              \sigma^2 = \frac1m \sum_i d_c(x_i, \mu)^2,

    .. math:: y_i = \exp^c_\beta\Big(\frac{\gamma}{\sqrt{\sigma^2 + \epsilon}}\,
              P^c_{\mu \to \beta}\big(\log^c_\mu x_i\big)\Big),

    so the batch is re-centred at the learned point :math:`\beta = \exp^c_0(b)` with dispersion
    :math:`\gamma^2\sigma^2/(\sigma^2 + \epsilon)` (parallel transport keeps Riemannian norms, and
    :math:`\|\log_\mu x\|_\mu = d_c(x, \mu)`). Running statistics for evaluation: ``running_mean`` moves along the
    geodesic towards each batch mean, :math:`\mu_r \leftarrow \gamma_{\mu_r \to \mu}(\text{momentum})`, and
    ``running_var`` :math:`\leftarrow (1 - \text{momentum})\,\text{running_var} + \text{momentum}\,\sigma^2`
    (Lou et al. use the same geodesic update). In eval mode :math:`\mu, \sigma^2` are the running values.

    Lou et al. use the Frechet mean (the minimiser of the summed squared distances); the gyromidpoint is its
    closed-form stand-in (the two agree for two points and for symmetric batches, not in general).

    Args:
        dim: width ``D`` of the points.
        c: curvature, > 0.
        momentum: weight of the batch statistics in the running ones, in (0, 1].
        eps: added to the variance, > 0.

    Parameters: ``mean`` :math:`b` ``(D,)`` (zeros: :math:`\beta = 0`) and ``scale`` :math:`\gamma` ``()`` (one).
    Shapes: ``x: (..., D)``, ``mask``: bool ``x.shape[:-1]`` or None -> ``(..., D)``; statistics over all real
    rows of the batch; padded rows output the origin.
    """

    def __init__(self, dim: int, *, c: float = 1.0, momentum: float = 0.1, eps: float = 1e-5) -> None:
        super().__init__()
        self.dim = positive_int("dim", dim)
        self.momentum = positive_number("momentum", momentum, at_most=1)
        self.eps = positive_number("eps", eps)
        self.curvature = Curvature(c)
        self.mean = nn.Parameter(torch.zeros(dim))
        self.scale = nn.Parameter(torch.ones(()))
        self.register_buffer("running_mean", torch.zeros(dim))
        self.register_buffer("running_var", torch.ones(()))

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        check_width(x, self.dim)
        check_rows_mask(x, mask)
        c = self.curvature()
        if self.training:
            rows = x.reshape(-1, self.dim)
            w = None if mask is None else mask.reshape(-1).to(x.dtype)
            mu = poincare.weighted_midpoint(rows, w, c=c)  # (D,)
            d2 = poincare.dist(rows, mu, c=c).square()
            var = d2.mean() if w is None else (d2 * w).sum() / w.sum().clamp_min(1.0)
            with torch.no_grad():
                self.running_mean.copy_(poincare.geodesic(self.momentum, self.running_mean, mu.detach(), c=c))
                self.running_var.mul_(1.0 - self.momentum).add_(self.momentum * var.detach())
        else:
            mu, var = self.running_mean, self.running_var
        beta = poincare.expmap0(self.mean, c=c)
        v = poincare.parallel_transport(mu, beta, poincare.logmap(mu, x, c=c), c=c)
        y = poincare.expmap(beta, v * (self.scale * torch.rsqrt(var + self.eps)), c=c)
        return zero_padded_rows(y, mask)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, momentum={self.momentum}, eps={self.eps}"


class PoincareLayerNorm(nn.Module):
    r"""Layer normalisation of each point in the tangent space at the origin:

    .. math:: y = \exp^c_0\Big(\gamma \odot \frac{u - \bar u\,\mathbf 1}{\sqrt{D\,(s^2 + \epsilon)}} + b\Big),
              \qquad u = \log^c_0 x,

    with :math:`\bar u`, :math:`s^2` the mean and (biased) variance of the ``D`` coordinates of ``u``: that is
    ``torch.nn.functional.layer_norm(u) / sqrt(D)`` with a learned elementwise affine map. The factor
    :math:`1/\sqrt D` gives the normalised tangent vector norm :math:`\sqrt{s^2/(s^2 + \epsilon)} \le 1` (a point
    at most :math:`2/\sqrt c` from the origin) for every width, where plain ``LayerNorm`` would give norm
    :math:`\sqrt D`: at ``D = 64`` a point 16 from the origin, at the float32 boundary. (The tangent-space
    construction, as in HNN's Mobius versions of Euclidean maps; Lou et al. only define the batch form.)

    Args:
        dim: width ``D`` of the points.
        c: curvature, > 0.
        eps: added to the variance, > 0.
        elementwise_affine: learn :math:`\gamma` (``weight``, ones) and :math:`b` (``bias``, zeros).

    Shapes: ``x: (..., D)`` -> ``(..., D)``, each row normalised on its own (no mask needed).
    """

    def __init__(self, dim: int, *, c: float = 1.0, eps: float = 1e-5, elementwise_affine: bool = True) -> None:
        super().__init__()
        self.dim = positive_int("dim", dim)
        self.eps = positive_number("eps", eps)
        flag("elementwise_affine", elementwise_affine)
        self.curvature = Curvature(c)
        self.weight = nn.Parameter(torch.ones(dim)) if elementwise_affine else None
        self.bias = nn.Parameter(torch.zeros(dim)) if elementwise_affine else None

    def forward(self, x: Tensor) -> Tensor:
        check_width(x, self.dim)
        c = self.curvature()
        u = torch.nn.functional.layer_norm(poincare.logmap0(x, c=c), (self.dim,), eps=self.eps) / math.sqrt(self.dim)
        if self.weight is not None:
            u = u * self.weight + self.bias
        return poincare.expmap0(u, c=c)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, eps={self.eps}, elementwise_affine={self.weight is not None}"
