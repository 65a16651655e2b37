"""LiDAR data for hypliloc: readers, pose maths, preprocessing cache, torch Dataset, simulator.

Modules (import the one you need; this package imports nothing heavy):
``poses`` (SE3, quaternions, log-quaternions, slerp, pose errors), ``oxford`` / ``vreloc`` / ``nclt`` / ``kitti``
(readers, numpy only), ``datasets`` (dataset definitions and splits), ``sampling`` (farthest point sampling),
``projection`` (spherical and BEV images), ``preprocess`` (the cache; ``hypliloc preprocess``), ``dataset``
(``LidarPoseDataset``, needs torch), ``simulator`` (``hypliloc simulate``).
"""
