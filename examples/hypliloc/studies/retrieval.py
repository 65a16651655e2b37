"""How much place information each cached input carries: nearest-neighbour retrieval on a preprocessing cache.

Every test scan is given the pose of the training scan whose input is closest (squared L2), for two inputs
(descriptors of :mod:`hypliloc.retrieval`):

* ``sph``: the spherical range image, averaged over 4 x 4 pixel blocks (the one ``hypliloc evaluate`` reports);
* ``points``: a 16 x 16 occupancy histogram of the cached points over +-40 m in the sensor's x-y plane.

It prints, per input, the mean / median translation error of the retrieved poses and the share within 10 m, beside
the constant mean-pose baseline and the oracle (the nearest training position). An input whose retrieval is no better
than the baseline gives the network nothing to localise with (docs/data.md, "The range image crop").

``python -m examples.hypliloc.studies.retrieval --cache data/sim/hypliloc_cache/sim-<key>-<source> [--split test]``
"""

from __future__ import annotations

import argparse

import numpy as np

from hypliloc.data.dataset import LidarPoseDataset
from hypliloc.retrieval import dataset_descriptors, nearest, occupancy_descriptor


def descriptors(cache: str, split: str) -> dict[str, np.ndarray]:
    """``{"sph": (M, h*w/16), "points": (M, 256), "t": (M, 3)}`` for the scans of ``split``."""
    ds = LidarPoseDataset(cache, split, modalities=("points",))
    occ = [occupancy_descriptor(ds[i]["points"].numpy()) for i in range(len(ds))]
    return {"sph": dataset_descriptors(ds), "points": np.array(occ), "t": ds.poses[:, :3, 3]}


def summary(err: np.ndarray) -> str:
    return f"{err.mean():7.1f} | {np.median(err):7.1f} | {100 * (err < 10).mean():5.1f} %"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", required=True, help="a preprocessing cache directory (hypliloc preprocess)")
    parser.add_argument("--split", default="test", choices=("val", "test"), help="query split (default: test)")
    args = parser.parse_args()
    train, query = descriptors(args.cache, "train"), descriptors(args.cache, args.split)
    print(f"{args.cache}: {len(train['t'])} training scans, {len(query['t'])} {args.split} scans\n")
    print("| poses from | mean (m) | median (m) | within 10 m |")
    print("|---|---|---|---|")
    for name in ("sph", "points"):
        err = np.linalg.norm(train["t"][nearest(train[name], query[name])] - query["t"], axis=1)
        print(f"| nearest {name} input | {summary(err)} |")
    baseline = np.linalg.norm(query["t"] - train["t"].mean(axis=0), axis=1)
    print(f"| constant mean pose | {summary(baseline)} |")
    oracle = np.linalg.norm(train["t"][nearest(train["t"], query["t"])] - query["t"], axis=1)
    print(f"| nearest training position (oracle) | {summary(oracle)} |")


if __name__ == "__main__":
    main()
