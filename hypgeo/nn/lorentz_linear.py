r"""Linear layers on the hyperboloid: HyboNet's fully hyperbolic linear layer and the Lorentz MLR.

``LorentzLinear`` is the fully hyperbolic linear layer of Chen, Han, Lin, Zhou, Li, Sun, Zhou, "Fully Hyperbolic
Neural Networks", ACL 2022 (HyboNet); ``LorentzMLR`` the Lorentz multinomial logistic regression of Bdeir,
Schwethelm, Landwehr, "Fully Hyperbolic Convolutional Neural Networks for Computer Vision", ICLR 2024.

Both take Lorentz points ``(..., D + 1)`` (time coordinate first) and read them by the rule of
:mod:`hypgeo.lorentz`: a tensor stands for the point of its space part, the time coordinate recomputed in float64
(:func:`hypgeo.lorentz.project`); ``LorentzLinear`` returns points whose time coordinate is computed from the
rounded space part, so they lie on the hyperboloid :math:`\langle y, y\rangle_L = -1/c` to the rounding of
:math:`y_0`.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from hypgeo import lorentz
from hypgeo.nn._checks import check_lorentz_width, flag, positive_int
from hypgeo.nn.maps import Curvature

__all__ = ["LorentzLinear", "LorentzMLR"]

#: HyboNet's margin of the normalised form: :math:`\sqrt{c}\, y_0 \ge 1.1`, the output at least
#: :math:`\operatorname{arcosh}(1.1)/\sqrt{c} \approx 0.44/\sqrt{c}` from the origin.
_TIME_MARGIN = 1.1
#: HyboNet's floor of the direction's norm in the normalised form (their clamp of :math:`\|Wx + b\|^2` at 1e-8):
#: below it the output moves linearly to the origin instead of jumping, so the gradient stays below
#: :math:`\sqrt{u(u + 2)} / (\sqrt{c}\, 10^{-4})`.
_DIRECTION_FLOOR = 1e-4


class LorentzLinear(nn.Module):
    r"""HyboNet's fully hyperbolic linear layer (Chen et al., ACL 2022, Section 3.1), hyperboloid to hyperboloid.

    Default form (``normalize=False``, their eq. for :math:`f_x(M)` before normalisation): a linear map of the
    whole ``D_in + 1`` vector gives the output's space part, and the time coordinate is recomputed from it:

    .. math:: y_{1:} = W x + b, \qquad y_0 = \sqrt{1/c + \|y_{1:}\|^2},

    with :math:`x_0` of the input recomputed from its space part first (the rule of :mod:`hypgeo.lorentz`), so
    ``W`` sees the point the tensor stands for. Normalised form (``normalize=True``): HyboNet's layer as their
    released code (``LorentzLinear``) runs it, at curvature :math:`-c`: one more output row
    :math:`t = v^\top x + b'` sets the distance from the origin through a sigmoid and the other rows the
    direction (the paper's equation puts :math:`\lambda\sigma(t)` as the norm of the space part, the code as
    the time coordinate less 1.1; the code's form is the one implemented),

    .. math:: \sqrt{c}\, y_0 = u + 1, \quad u = \lambda\, \sigma(t) + 0.1, \qquad
              y_{1:} = \frac{\sqrt{u\,(u + 2)}}{\sqrt{c}}\, \frac{W x + b}{\|W x + b\|},

    :math:`\lambda = \exp(\text{log_scale})` learnable (initialised to 10 as HyboNet), :math:`\sqrt{u(u + 2)}
    = \sqrt{(\sqrt c y_0)^2 - 1}` written without the subtraction; the output's radius is then at most
    :math:`\operatorname{arcosh}(\lambda + 1.1)/\sqrt{c}`. The direction's norm :math:`\|Wx + b\|` is floored at
    1e-4 as HyboNet's code floors its square at 1e-8: below it the output moves linearly to the origin, where a
    float64 floor such as 1e-150 would give gradients of 1e150 (NaN in float32) as :math:`Wx + b \to 0`.

    The matrix product runs in the input's dtype (under autocast, in the autocast dtype); the input's time
    coordinate, the normalised form's time row :math:`t` (a per-row scalar whose rounding the slope of
    :math:`\sigma` would amplify), its radius and its direction are float64. Initialisation as HyboNet's code:
    :math:`W \sim U(\pm 1/\sqrt{n_{rows}})` with its time column (the one acting on :math:`x_0`) zero, ``b = 0``.

    Args:
        in_features: space width ``D_in`` of the input points (a positive int; the tensors have ``D_in + 1``).
        out_features: space width ``D_out`` of the output points.
        c: curvature magnitude (> 0) of both hyperboloids.
        bias: learn the offsets ``b`` (and ``b'``).
        normalize: HyboNet's normalised form (above) instead of the plain map.

    Parameters: ``weight`` ``(D_out, D_in + 1)`` (normalised form: ``(D_out + 1, D_in + 1)``, row 0 the
    :math:`v` of the time row), ``bias`` ``(D_out,)`` (``(D_out + 1,)``) or None, and in the normalised form
    ``log_scale`` ``()``.

    Shapes: ``x: (..., D_in + 1)`` -> ``(..., D_out + 1)`` in the dtype of ``x``.
    """

    def __init__(self, in_features: int, out_features: int, *, c: float = 1.0, bias: bool = True,
                 normalize: bool = False) -> None:
        super().__init__()
        self.in_features = positive_int("in_features", in_features)
        self.out_features = positive_int("out_features", out_features)
        flag("bias", bias)
        self.normalize = flag("normalize", normalize)
        self.curvature = Curvature(c)
        rows = out_features + 1 if normalize else out_features
        bound = 1.0 / math.sqrt(rows)
        weight = torch.empty(rows, in_features + 1).uniform_(-bound, bound)
        weight[:, 0] = 0.0
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(torch.zeros(rows)) if bias else None
        self.log_scale = nn.Parameter(torch.tensor(math.log(10.0))) if normalize else None

    def forward(self, x: Tensor) -> Tensor:
        check_lorentz_width(x, self.in_features)
        c = self.curvature()
        xp = lorentz.project(x, c=c)
        if not self.normalize:
            return lorentz.from_space(torch.nn.functional.linear(xp, self.weight, self.bias).to(x.dtype), c=c)
        b = (None, None) if self.bias is None else (self.bias[:1], self.bias[1:])
        s = torch.nn.functional.linear(xp, self.weight[1:], b[1]).double()
        # the time row, a per-row scalar whose rounding the sigmoid's slope amplifies: float64
        t = torch.nn.functional.linear(xp.double(), self.weight[:1].double(), None if b[0] is None else b[0].double())
        u = torch.exp(self.log_scale.double()) * torch.sigmoid(t) + (_TIME_MARGIN - 1.0)
        norm = torch.linalg.vector_norm(s, dim=-1, keepdim=True).clamp_min(_DIRECTION_FLOOR)
        space = torch.sqrt(u * (u + 2.0)) / math.sqrt(c) * (s / norm)
        return lorentz.from_space(space.to(x.dtype), c=c)

    def extra_repr(self) -> str:
        return (f"in_features={self.in_features}, out_features={self.out_features}, bias={self.bias is not None}, "
                f"normalize={self.normalize}")


class LorentzMLR(nn.Module):
    r"""Lorentz multinomial logistic regression (Bdeir, Schwethelm, Landwehr, ICLR 2024, Section 4.1, "Lorentz
    MLR"): class ``k`` has the Lorentz hyperplane :math:`H_k = \{x : \langle w_k, x\rangle_L = 0\}` with

    .. math:: w_k = \big(\sinh(\sqrt{c}\, a_k)\, \|z_k\|,\ \cosh(\sqrt{c}\, a_k)\, z_k\big),

    the hyperplane through the point at signed distance :math:`a_k` from the origin along :math:`z_k`,
    orthogonal there to the geodesic from the origin; the logit is the signed distance to it times the norm
    factor :math:`\beta_k = \|w_k\|_L = \|z_k\|`:

    .. math:: v_k(x) = \frac{\beta_k}{\sqrt{c}}\, \operatorname{arsinh}\Big(\sqrt{c}\, \frac{\alpha_k}{\beta_k}
              \Big), \qquad \alpha_k = \langle w_k, x\rangle_L = \cosh(\sqrt{c}\, a_k)\, \langle z_k, x_{1:}\rangle
              - \sinh(\sqrt{c}\, a_k)\, \|z_k\|\, x_0,

    which is their :math:`\operatorname{sign}(\alpha)\,\beta\, |\operatorname{arsinh}(\sqrt{-K}\alpha/\beta)|
    /\sqrt{-K}` at :math:`K = -c` (arsinh is odd). The signed distance from ``x`` to :math:`H_k` is
    :math:`\operatorname{arsinh}(\sqrt{c}\,\langle w_k, x\rangle_L / \|w_k\|_L)/\sqrt{c}`, positive on the side
    :math:`w_k` points to (tested against the foot of the perpendicular and a search over the hyperplane in
    tests/hypgeo/nn/test_lorentz_linear.py). Here :math:`\beta_k` is :math:`\|z_k\|` itself, not their
    :math:`\sqrt{\|w_{k,1:}\|^2 - w_{k,0}^2}`, which cancels by :math:`\cosh^2(\sqrt c a_k)`.

    Numerics: float64 throughout, :math:`x_0` recomputed from the space part; :math:`\alpha_k` subtracts two terms
    of size :math:`\cosh(\sqrt c a_k)\|z_k\| e^{r}` for a point at radius :math:`r`, so its float64 rounding is
    about :math:`10^{-16} e^{r}` of that size (3e-10 at radius 15). A class with :math:`z_k = 0` has logit 0.
    Initialisation as their code: :math:`a_k, z_k \sim U(\pm 1/\sqrt{D})`.

    Args:
        in_features: space width ``D`` of the input points (a positive int; the tensors have ``D + 1``).
        num_classes: number of classes ``K``.
        c: curvature magnitude, > 0.

    Parameters: ``a`` ``(K,)`` and ``z`` ``(K, D)``: ``K (D + 1)`` numbers.

    Shapes: ``x: (..., D + 1)`` -> logits ``(..., K)`` in the dtype of ``x``.
    """

    def __init__(self, in_features: int, num_classes: int, *, c: float = 1.0) -> None:
        super().__init__()
        self.in_features = positive_int("in_features", in_features)
        self.num_classes = positive_int("num_classes", num_classes)
        self.curvature = Curvature(c)
        bound = 1.0 / math.sqrt(in_features)
        self.a = nn.Parameter(torch.empty(num_classes).uniform_(-bound, bound))
        self.z = nn.Parameter(torch.empty(num_classes, in_features).uniform_(-bound, bound))

    def forward(self, x: Tensor) -> Tensor:
        check_lorentz_width(x, self.in_features)
        c = self.curvature()
        sqrt_c = math.sqrt(c)
        x64 = lorentz.project(x.double(), c=c)
        z = self.z.double()
        nz = torch.linalg.vector_norm(z, dim=-1)  # (K,) = beta
        safe = torch.where(nz > 0, nz, torch.ones_like(nz))
        a = sqrt_c * self.a.double()
        # alpha / beta: cosh(a) <z/|z|, x_s> - sinh(a) x_0 (0 for z = 0)
        ratio = (torch.cosh(a) * (x64[..., 1:] @ (z / safe[:, None]).t())
                 - torch.sinh(a) * torch.where(nz > 0, 1.0, 0.0) * x64[..., :1])
        return (nz / sqrt_c * torch.asinh(sqrt_c * ratio)).to(x.dtype)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, num_classes={self.num_classes}"
