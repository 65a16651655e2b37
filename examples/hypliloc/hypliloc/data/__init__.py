"""LiDAR data for hypliloc: readers, pose maths, preprocessing cache, torch Dataset.

Modules (import the one you need; this package imports nothing heavy):
``poses`` (SE3, quaternions, log-quaternions, slerp, pose errors), ``oxford`` / ``vreloc`` / ``nclt`` /
``kitti`` (readers, numpy only), ``registry`` (the dataset definitions: sensors, runs, splits), ``sampling`` (farthest
point sampling), ``projection`` (spherical and BEV images), ``preprocess`` (the cache; ``hypliloc preprocess``),
``dataset`` (``LidarPoseDataset``, needs torch). The simulator that writes the Oxford layout is
:mod:`hypliloc.sim`.
"""
