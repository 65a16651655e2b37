r"""The one parametrisation of a learnable curvature, geoopt's, and the one rule for loading a saved curvature,
shared by ``PoincareBall`` and the ``hypgeo.nn`` layers (``hypgeo.nn.Curvature``).

A learnable curvature magnitude ``c > 0`` is stored as the unconstrained parameter ``isp_c`` ("inverse softplus
of c") with

.. math::
    c = \operatorname{softplus}(\mathrm{isp}_c) = \log(1 + e^{\mathrm{isp}_c}),             \qquad (1)

    \mathrm{isp}_c = \log(e^{c} - 1) = c + \log(1 - e^{-c}),                                 \qquad (2)

so every value of ``isp_c`` gives a ``c > 0``, and a checkpoint of one (``...isp_c``) loads into the other and
into ``geoopt.PoincareBall``. Form (2) is the one evaluated: ``exp(c) - 1`` overflows float32 for ``c > 88``, while
``c + log(-expm1(-c))`` is finite for every ``c > 0`` and exact to rounding (``expm1`` has no cancellation).

Loading a saved curvature (:func:`refuse_another_curvature`, the one rule of both holders):

* a learnable curvature loads the saved value (it is state, like any weight);
* a fixed curvature refuses a saved value that is not its own, with a ``ValueError`` naming the key and both
  values. A fixed ``c`` is part of the model's definition, like a layer's shape: it is a Python float inside
  compiled graphs, and modules may have read it at construction, so adopting another value could not update
  every copy, and would run the loaded weights in a geometry the code does not say. Refusing keeps the model what
  its code builds, and the message names the ``c`` to build it with.

The saved value may be a layer's fixed ``c`` (key ``c``, float64) or an ``isp_c`` (a ball's state, a learnable
layer's, geoopt's); it is "the same" when its ``isp_c`` (eq. (2) of a saved ``c``, in float64) is within
``4 eps max(1, |isp_c|)`` of this holder's, ``eps`` that of float32 or of the saved dtype where coarser: an
``isp_c`` is made in torch's default dtype (float32, geoopt's too) and keeps that rounding through a later
``.double()``, so this admits the roundings and casts of one value, never another curvature worth the name.
geoopt's ball evaluates ``log(exp(c) - 1)`` in float32, which below ``c = 0.05`` may hold another curvature than
the one asked for (``c = 1e-4`` is held as ``1.000116e-4``): such a checkpoint is refused, its message naming the
value to build with.

The earlier form of a learnable layer curvature, ``c = exp(log_c)`` (key ``...log_c``), is converted by
:func:`migrate_log_c`, the one place of that conversion: both holders call it while loading, and so do readers
of whole checkpoints (``hypliloc.checkpoint``); its public name is ``hypgeo.nn.maps.migrate_log_c``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from hypgeo._limits import machine_eps

__all__: list[str] = []  # a private module: its names are imported from here by name, not exported

#: the name of the raw parameter in a ``state_dict``, as geoopt's
PARAMETER = "isp_c"
#: the key of a layer's fixed curvature: ``c`` itself, a float64 buffer
FIXED = "c"
#: the key of the earlier parametrisation of a learnable layer curvature, ``c = exp(log_c)``
EARLIER = "log_c"
#: "the same curvature": saved and own ``isp_c`` within this many eps (float32's, or the saved dtype's where coarser)
#: times ``max(1, |isp_c|)``
SAME_WITHIN_EPS = 4


def curvature_of(isp_c: Tensor) -> Tensor:
    """``c = softplus(isp_c)``, eq. (1): positive and differentiable for every ``isp_c``; same shape and dtype."""
    return F.softplus(isp_c)


def isp_of(c: Tensor) -> Tensor:
    """``isp_c = c + log(-expm1(-c))``, eq. (2), the inverse of :func:`curvature_of` for ``c > 0``; same shape."""
    return c + torch.log(-torch.expm1(-c))


def isp_parameter(c64: Tensor, requires_grad: bool = True) -> torch.nn.Parameter:
    """The parameter ``isp_c`` of a curvature ``c64`` (a float64 tensor of validated values ``> 0``): eq. (2)
    evaluated in float64, then rounded once to torch's default dtype (geoopt's dtype for it)."""
    return torch.nn.Parameter(isp_of(c64).to(torch.get_default_dtype()), requires_grad=requires_grad)


def migrate_log_c(state_dict: dict, prefix: str = "") -> list[str]:
    r"""Convert, in place, every curvature of the earlier form :math:`c = e^{\mathrm{log\_c}}` in ``state_dict``
    whose key starts with ``prefix`` and names ``log_c`` (the key after ``prefix``, or its last dotted part): the key
    becomes ``...isp_c`` holding eq. (2) of :math:`c = \exp(\mathrm{log\_c})`, evaluated in float64 and rounded once
    to the saved dtype. The keys keep their order; a ``log_c`` whose ``isp_c`` is also present is left as it is (a
    state of both forms is not one this converts).

    Returns:
        the ``isp_c`` keys written, in the state's order (a reader of optimiser state converts their moments).
    """
    def old(key: str) -> bool:
        rest = key[len(prefix):] if key.startswith(prefix) else None
        return rest is not None and (rest == EARLIER or rest.endswith("." + EARLIER))

    new_key = {k: k[: -len(EARLIER)] + PARAMETER for k in state_dict if old(k)}
    new_key = {k: n for k, n in new_key.items() if n not in state_dict}
    if not new_key:
        return []
    items = list(state_dict.items())
    state_dict.clear()
    for key, value in items:
        if key in new_key:
            key, value = new_key[key], isp_of(torch.exp(value.to(torch.float64))).to(value.dtype)
        state_dict[key] = value
    return list(new_key.values())


def refuse_another_curvature(state_dict: dict, prefix: str, c64: Tensor, holder: str) -> None:
    """The rule for a fixed curvature ``c64`` (float64, 0-dim or ``(B, 1)``) meeting a saved one: raise
    ``ValueError`` if ``state_dict`` holds under ``prefix`` a curvature (a layer's fixed ``c`` or an ``isp_c``; call
    :func:`migrate_log_c` first) that is not the same as ``c64`` (module docstring). A saved tensor of another shape
    is left to ``load_state_dict``'s own size check. ``holder`` names the object in the message ("layer", "ball").
    """
    ours = isp_of(c64.detach().to(torch.float64))
    for name in (FIXED, PARAMETER):
        key = prefix + name
        saved = state_dict.get(key)
        if not isinstance(saved, Tensor) or saved.shape != c64.shape or not saved.is_floating_point():
            continue
        theirs = saved.detach().to(device=ours.device, dtype=torch.float64)
        c_theirs = theirs if name == FIXED else curvature_of(theirs)
        theirs = isp_of(theirs) if name == FIXED else theirs
        eps = max(machine_eps(saved.dtype), machine_eps(torch.float32))
        tol = SAME_WITHIN_EPS * eps * ours.abs().clamp_min(1.0)
        differ = ~((theirs - ours).abs() <= tol)
        if bool(differ.any()):
            i = int(differ.flatten().nonzero()[0])
            at = "" if c64.dim() == 0 else f" (row {i} of {c64.shape[0]})"
            saved_c, own_c = _to_saved_precision(float(c_theirs.flatten()[i]), saved.dtype), float(c64.flatten()[i])
            raise ValueError(
                f"{key}: the checkpoint was saved with curvature c={saved_c}{at}, this {holder} has c={own_c!r}; "
                f"build the {holder} with c={saved_c} to load it (a fixed curvature never takes another value)"
            )


def _to_saved_precision(c: float, dtype: torch.dtype) -> str:
    """``c`` with the significant digits a value saved in ``dtype`` holds (all of them for float64): the ``c`` of a
    float32 ``isp_c`` of 0.7 reads 0.7, not 0.699999988."""
    if dtype == torch.float64:
        return repr(c)
    return f"{c:.{math.ceil(-math.log10(machine_eps(dtype)))}g}"
