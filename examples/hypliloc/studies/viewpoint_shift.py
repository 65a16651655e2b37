"""How close a synthetic viewpoint (``hypliloc.data.viewpoint``) comes to what the moved sensor really sees.

For scans along the default city's first training run, the simulator renders the scan at the sensor pose ``T`` and
again at ``T`` moved by ``d`` in the sensor frame (same parked cars, no range noise or dropout, so only geometry
differs). The first range image, shifted by ``d`` with :func:`hypliloc.data.viewpoint.shift_range_image`, is compared
pixel by pixel with the second, beside the unshifted first image (what training sees without the augmentation).
Printed per move length: the share of pixels filled in both, the share the truth fills and the synthetic image leaves
empty (holes), the reverse, and the median / 90th-percentile range error (m) over pixels filled in both.

``python -m examples.hypliloc.studies.viewpoint_shift [--scans 40] [--shifts 0.5 1 2 3]``
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from hypliloc.data.registry import get_dataset
from hypliloc.data.preprocess import PRESETS as PREPROCESS_PRESETS
from hypliloc.data.projection import spherical_projection
from hypliloc.sim.city import build_city
from hypliloc.sim.simulator import PRESETS as SIM_PRESETS
from hypliloc.sim.simulator import _plan_runs, _sensor_pose, simulate_scan
from hypliloc.data.viewpoint import RangeImageGeometry, shift_range_image


def compare(synthetic: np.ndarray, truth: np.ndarray, max_range: float) -> dict[str, float]:
    both = (synthetic > 0) & (truth > 0)
    err = np.abs(synthetic[both] - truth[both]) * max_range
    n = truth.size
    return {
        "both": both.sum() / n,
        "holes": ((truth > 0) & (synthetic == 0)).sum() / n,
        "extra": ((truth == 0) & (synthetic > 0)).sum() / n,
        "median_m": float(np.median(err)),
        "p90_m": float(np.percentile(err, 90)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=40, help="scans along the first training run (default 40)")
    parser.add_argument("--shifts", type=float, nargs="*", default=[0.5, 1.0, 2.0, 3.0], help="move lengths (m)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    sim = SIM_PRESETS["default"]
    sensor = dataclasses.replace(sim.sensor, range_noise=0.0, dropout=0.0)
    city = build_city(sim.city, sim.seed)
    run = _plan_runs(sim, city)[0]
    scene = city.scene.with_boxes(run.cars)
    spec = get_dataset("sim").sensor
    pre = PREPROCESS_PRESETS["tiny"]
    geometry = RangeImageGeometry(pre.height, pre.width, spec.fov_up_deg, spec.fov_down_deg, spec.max_range)

    def render(T: np.ndarray) -> np.ndarray:
        points = simulate_scan(scene, sensor, T, np.random.default_rng(0)).T
        return spherical_projection(points, pre.height, pre.width, fov_up_deg=spec.fov_up_deg,
                                    fov_down_deg=spec.fov_down_deg, max_range=spec.max_range, z_up=spec.z_up)

    rng = np.random.default_rng(args.seed)
    picks = np.linspace(0, len(run.scan_times_us) - 1, args.scans).astype(int)
    print(f"{args.scans} scans of {run.name}, {pre.height} x {pre.width} range image, moves in a random horizontal "
          "direction\n")
    print("| move (m) | image | filled in both | holes | extra | median error (m) | p90 error (m) |")
    print("|---|---|---|---|---|---|---|")
    for length in args.shifts:
        rows: dict[str, list[dict]] = {"shifted": [], "unshifted": []}
        for k in picks:
            T = _sensor_pose(sim, run, int(run.scan_times_us[k]))[0]
            angle = rng.uniform(0, 2 * np.pi)
            d = length * np.array([np.cos(angle), np.sin(angle), 0.0])  # sensor frame (z down: horizontal x-y)
            moved = T.copy()
            moved[:3, 3] += T[:3, :3] @ d
            truth, image = render(moved), render(T)
            d_zup = d * np.array([1.0, -1.0, -1.0])  # the projection's z-up frame of a z-down sensor
            rows["shifted"].append(compare(shift_range_image(image, d_zup, geometry), truth, spec.max_range))
            rows["unshifted"].append(compare(image, truth, spec.max_range))
        for name, stats in rows.items():
            mean = {key: np.mean([s[key] for s in stats]) for key in stats[0]}
            print(f"| {length:g} | {name} | {100 * mean['both']:.1f} % | {100 * mean['holes']:.1f} % | "
                  f"{100 * mean['extra']:.1f} % | {mean['median_m']:.2f} | {mean['p90_m']:.2f} |")


if __name__ == "__main__":
    main()
