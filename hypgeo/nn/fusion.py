r"""A two-space attention block: attention on node features in Euclidean space and on their image in the Poincare
ball, summed with learnable weights.

.. math::
    x^{E} = x, \qquad x^{H} = \mathrm{proj}\big(\exp^c_0(x)\big), \qquad
    y = w^{E}\, \mathrm{Att}_E(x^{E}) + w^{H}\, \mathrm{Att}_H(x^{H}),

with :math:`\exp^c_0` the exponential map at the origin (Ganea et al., NeurIPS 2018, "Hyperbolic neural
networks", eq. 13 at x = 0; ``ToPoincare``), :math:`\mathrm{Att}_E` a ``MetricAttention``,
:math:`\mathrm{Att}_H` attention on the ball points (two forms, ``DualSpaceAttention``) and :math:`w^E, w^H`
learnable scalars, initialised to 1. The module is ``fusion`` because it fuses two spaces; the hypliloc example's
feature fusion block (``hypliloc.model.fusion``) uses it as its space-specific interaction: see
examples/hypliloc/hypliloc/model/config.py for the settings the paper uses.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from hypgeo.nn._checks import flag, one_of, positive_number
from hypgeo.nn.attention import AttentionStyle, HyperbolicAttention, MetricAttention, _check_metric, resolve_style
from hypgeo.nn.maps import FromPoincare, ToPoincare, check_curvature

__all__ = ["DualSpaceAttention", "HYPERBOLIC_BRANCHES"]

#: the forms ``hyperbolic`` of ``DualSpaceAttention`` accepts (see its docstring)
HYPERBOLIC_BRANCHES = ("ball_coordinates", "geodesic")


class DualSpaceAttention(nn.Module):
    r"""A Euclidean and a hyperbolic attention branch on the same nodes, summed with learnable weights.

    Branches (the module docstring has the formula):

    - Euclidean, :math:`\mathrm{Att}_E`: ``MetricAttention`` on ``x``.
    - Hyperbolic, ``hyperbolic="ball_coordinates"``: :math:`\mathrm{Att}_H` is ``MetricAttention`` applied to
      the coordinates of the ball points :math:`x^H = \mathrm{proj}(\exp^c_0(x))` as if they were Euclidean
      vectors; no log map back, so the branch's output is a Euclidean vector.
    - Hyperbolic, ``hyperbolic="geodesic"``: :math:`\mathrm{Att}_H(x^H) = \log^c_0(\mathrm{HA}(x^H))`, with
      :math:`\mathrm{HA}` the ``HyperbolicAttention`` (distance scores, gyromidpoint) and :math:`\log^c_0` its
      inverse map (Ganea et al. 2018, eq. 14 at x = 0), so both branches add in the same (tangent) space.

    The branch's sub-layers (``to_ball``, and for ``"geodesic"`` the attention and ``from_ball``) hold one
    ``Curvature`` object between them, so a learnable ``c`` is the same number in the exp map, the distances and the
    log map, and moves in all of them at once (each sub-layer's ``state_dict`` keys stay as they were).

    Args:
        dim: node width ``C``, a positive int.
        heads: attention heads, a positive int dividing ``dim``.
        c: curvature of the hyperbolic branch, a finite number > 0 (default 0.1).
        metric: passed to every ``MetricAttention`` (see there), as are the next three.
        metric_init: the start of :math:`M` (None: the one ``metric`` can start from).
        share_metric: one :math:`M` for all heads, or one per head (a bool).
        style: what surrounds each attention product (an ``AttentionStyle`` or a preset name: ``"plain"``,
            ``"layernorm_relu"``, ``"transformer"``).
        hyperbolic: ``"ball_coordinates"`` or ``"geodesic"`` (``HYPERBOLIC_BRANCHES``).
        clip_r: feature clipping radius of the ``ToPoincare`` map into the ball, > 0 (None: no clipping).
        max_radius: projection radius of that map, > 0 (None: the dtype's default boundary).
        learnable_c: learn ``c`` (as ``softplus(isp_c)``, starting at ``c``), shared by the branch's sub-layers.
        euclidean_branch: False drops the Euclidean branch (:math:`y = w^H \mathrm{Att}_H(x^H)`).
        hyperbolic_branch: False drops the hyperbolic branch (:math:`y = w^E \mathrm{Att}_E(x)`); at least one
            branch must stay.

    ``branch_weights`` holds :math:`(w^E, w^H)` (only the weights of the branches in use), initialised to ones.

    Shapes: ``x: (B, N, C)``, ``mask: (B, N)`` bool, ``ball_x: (B, N, C)`` or None -> ``(B, N, C)``.
    ``ball_x``, when given, is what the hyperbolic branch maps into the ball instead of ``x`` (e.g. the nodes
    before an l2 normalisation that ``x`` went through, so that ``exp_0`` sees their norms).
    """

    def __init__(
        self,
        dim: int,
        heads: int = 8,
        c: float = 0.1,
        *,
        metric: str | None = "free",
        metric_init: str | None = None,
        share_metric: bool = True,
        style: str | AttentionStyle = "plain",
        hyperbolic: str = "ball_coordinates",
        clip_r: float | None = None,
        max_radius: float | None = None,
        learnable_c: bool = False,
        euclidean_branch: bool = True,
        hyperbolic_branch: bool = True,
    ) -> None:
        super().__init__()
        one_of("hyperbolic", hyperbolic, HYPERBOLIC_BRANCHES, "hyperbolic branch")
        # checked here as well as in the sub-layers, so a configuration without the sub-layer that reads an
        # argument still refuses a bad value of it
        check_curvature(c)
        positive_number("clip_r", clip_r, none_ok=True)
        positive_number("max_radius", max_radius, none_ok=True)
        _check_metric(metric, metric_init)
        resolve_style(style)
        for name, value in (("share_metric", share_metric), ("learnable_c", learnable_c),
                            ("euclidean_branch", euclidean_branch), ("hyperbolic_branch", hyperbolic_branch)):
            flag(name, value)
        if not (euclidean_branch or hyperbolic_branch):
            raise ValueError("euclidean_branch=False and hyperbolic_branch=False leave no branch; keep at least one")
        self.hyperbolic_mode = hyperbolic

        def metric_attention() -> MetricAttention:
            return MetricAttention(
                dim, heads, metric=metric, metric_init=metric_init, share_metric=share_metric, style=style
            )

        self.euclidean = metric_attention() if euclidean_branch else None
        self.to_ball = (
            ToPoincare(c, learnable_c=learnable_c, clip_r=clip_r, max_radius=max_radius) if hyperbolic_branch else None
        )
        self.hyperbolic: nn.Module | None = None
        self.from_ball = None
        if hyperbolic_branch:
            if hyperbolic == "ball_coordinates":
                self.hyperbolic = metric_attention()
            else:
                self.hyperbolic = HyperbolicAttention(dim, heads, c)
                self.from_ball = FromPoincare(c)
                self.hyperbolic.curvature = self.to_ball.curvature  # one c for the whole branch (class docstring)
                self.from_ball.curvature = self.to_ball.curvature
        self.branch_weights = nn.Parameter(torch.ones(int(euclidean_branch) + int(hyperbolic_branch)))

    @property
    def c(self) -> float | Tensor | None:
        """The hyperbolic branch's current curvature (None without that branch)."""
        return None if self.to_ball is None else self.to_ball.c

    def forward(self, x: Tensor, mask: Tensor | None = None, ball_x: Tensor | None = None) -> Tensor:
        if ball_x is not None and ball_x.shape != x.shape:
            raise ValueError(f"ball_x has shape {tuple(ball_x.shape)}, expected x's {tuple(x.shape)}")
        branches = []
        if self.euclidean is not None:
            branches.append(self.euclidean(x, mask=mask))
        if self.hyperbolic is not None:
            h = self.hyperbolic(self.to_ball(x if ball_x is None else ball_x), mask=mask)
            if self.from_ball is not None:
                h = self.from_ball(h)
            branches.append(h)
        out = self.branch_weights[0] * branches[0]
        if len(branches) == 2:
            out = out + self.branch_weights[1] * branches[1]
        return out

    def extra_repr(self) -> str:
        learnable = self.to_ball is not None and self.to_ball.curvature.learnable
        return f"hyperbolic={self.hyperbolic_mode!r}" + (", learnable_c=True" if learnable else "")
