"""hypgeo: numerically careful hyperbolic geometry for PyTorch.

``hypgeo.poincare`` holds the functional maths of the Poincare ball, ``hypgeo.PoincareBall`` is the
manifold object (a geoopt manifold), and ``hypgeo.nn`` holds the layers.
"""

__version__ = "0.1.0"

from hypgeo import lorentz  # noqa: E402  (Lorentz/Klein conversions)
from hypgeo import poincare  # noqa: E402  (functional Poincare-ball ops)
from hypgeo import nn  # noqa: E402  (layers: maps, Mobius linear, attention, fusion)
from hypgeo.manifold import PoincareBall  # noqa: E402  (the geoopt manifold)

__all__ = ["PoincareBall", "lorentz", "poincare"]
