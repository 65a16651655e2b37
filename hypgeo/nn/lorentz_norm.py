r"""Batch normalisation on the hyperboloid (Bdeir, Schwethelm, Landwehr, "Fully Hyperbolic Convolutional Neural
Networks for Computer Vision", ICLR 2024, Section 4.2, "Lorentz batch normalization").

Points ``(..., D + 1)``, time coordinate first, read by the rule of :mod:`hypgeo.lorentz` (a tensor stands for
the point of its space part), with an optional ``mask`` shaped like the points without their last axis
(``(B, N)`` for node sets, True for real tokens); padded rows output the origin and never change the outputs of
real ones. The maths is :mod:`hypgeo.lorentz`'s (``centroid``, ``dist``, ``logmap``, ``transp``, ``expmap``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from hypgeo import lorentz
from hypgeo.nn._checks import check_lorentz_width, check_rows_mask, positive_int, positive_number
from hypgeo.nn.maps import Curvature

__all__ = ["LorentzBatchNorm"]


class LorentzBatchNorm(nn.Module):
    r"""Lorentz batch normalisation (Bdeir et al., ICLR 2024, Section 4.2): the Lorentz centroid as the batch mean,
    the Frechet variance as the dispersion, re-centring by parallel transport to a learned mean and re-scaling in
    its tangent space. Over the (real) rows :math:`x_i` of a batch, in training:

    .. math:: \mu = \mathrm{centroid}(\{x_i\}) \;(\text{lorentz.centroid}), \qquad
              \sigma^2 = \frac1m \sum_i d(x_i, \mu)^2,

    .. math:: y_i = \exp_\beta\Big(\frac{\gamma}{\sqrt{\sigma^2 + \epsilon}}\,
              P_{\mu \to \beta}\big(\log_\mu x_i\big)\Big),

    so the batch is re-centred at the learned point :math:`\beta = \exp_o((0, b))` with dispersion
    :math:`\gamma^2\sigma^2/(\sigma^2 + \epsilon)` (parallel transport keeps Minkowski norms, and
    :math:`\|\log_\mu x\|_L = d(x, \mu)`). Running statistics for evaluation, as Bdeir et al.'s code keeps them:
    ``running_mean`` :math:`\leftarrow \mathrm{centroid}(\{\mu_r, \mu\}, \{1 - \text{momentum},
    \text{momentum}\})` and ``running_var`` :math:`\leftarrow (1 - \text{momentum})\,\text{running_var} +
    \text{momentum}\,\sigma^2`; in eval mode :math:`\mu, \sigma^2` are the running values.

    The Lorentz centroid (Law et al., ICML 2019) minimises the summed squared *Lorentzian* distances, the
    closed-form stand-in for the Frechet mean (which minimises the summed squared geodesic distances); the two
    agree for two points with equal weights and for symmetric batches. Bdeir et al.'s released code rescales by
    :math:`\gamma / (\bar d + \epsilon)` with :math:`\bar d` the mean distance; this layer keeps the Frechet
    variance of their equations (as :class:`hypgeo.nn.PoincareBatchNorm` does on the ball).

    Args:
        dim: space width ``D`` of the points (the tensors have ``D + 1`` coordinates).
        c: curvature magnitude, > 0.
        momentum: weight of the batch statistics in the running ones, in (0, 1].
        eps: added to the variance, > 0.

    Parameters: ``mean`` :math:`b` ``(D,)`` (zeros: :math:`\beta` the origin) and ``scale`` :math:`\gamma` ``()``
    (one). Buffers: ``running_mean`` ``(D + 1,)`` (the origin) and ``running_var`` ``()`` (one).

    Shapes: ``x: (..., D + 1)``, ``mask``: bool ``x.shape[:-1]`` or None -> ``(..., D + 1)``; statistics over all
    real rows of the batch; padded rows output the origin.
    """

    def __init__(self, dim: int, *, c: float = 1.0, momentum: float = 0.1, eps: float = 1e-5) -> None:
        super().__init__()
        self.dim = positive_int("dim", dim)
        self.momentum = positive_number("momentum", momentum, at_most=1)
        self.eps = positive_number("eps", eps)
        self.curvature = Curvature(c)
        self.mean = nn.Parameter(torch.zeros(dim))
        self.scale = nn.Parameter(torch.ones(()))
        self.register_buffer("running_mean", lorentz.from_space(torch.zeros(dim), c=c))
        self.register_buffer("running_var", torch.ones(()))

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        check_lorentz_width(x, self.dim)
        check_rows_mask(x, mask)
        c = self.curvature()
        if self.training:
            rows = x.reshape(-1, self.dim + 1)
            w = None if mask is None else mask.reshape(-1).to(x.dtype)
            mu = lorentz.centroid(rows, w, c=c)  # (D + 1,)
            d2 = lorentz.dist(rows, mu, c=c).square()
            var = d2.mean() if w is None else (d2 * w).sum() / w.sum().clamp_min(1.0)
            with torch.no_grad():
                pair = torch.stack([self.running_mean, mu.detach().to(self.running_mean.dtype)])
                weights = torch.tensor([1.0 - self.momentum, self.momentum], dtype=pair.dtype, device=pair.device)
                self.running_mean.copy_(lorentz.centroid(pair, weights, c=c))
                self.running_var.mul_(1.0 - self.momentum).add_(self.momentum * var.detach())
        else:
            mu, var = self.running_mean, self.running_var
        beta = lorentz.expmap0(torch.nn.functional.pad(self.mean, (1, 0)), c=c)
        v = lorentz.transp(mu, beta, lorentz.logmap(mu, x, c=c), c=c)
        y = lorentz.expmap(beta, v * (self.scale * torch.rsqrt(var + self.eps)), c=c)
        if mask is None:
            return y
        return lorentz.from_space(y[..., 1:] * mask.unsqueeze(-1).to(y.dtype), c=c)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, momentum={self.momentum}, eps={self.eps}"
