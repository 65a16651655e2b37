"""hypliloc: HypLiLoc (Wang et al., CVPR 2023) LiDAR pose regression, built on hypgeo."""

__version__ = "0.1.0"
