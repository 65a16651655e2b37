"""Dataset definitions: sensors, runs, the paper's splits, and how to index a run's scans and poses.

Every dataset has ``train`` / ``val`` / ``test`` splits. The paper has no validation split for the real datasets;
here ``val`` is the last ``val_fraction`` (10 %) of every training run by time and ``train`` the first 90 %, so model
selection never looks at a test run. The simulated city and KITTI (which has no published pose-regression split)
take all three splits from ``<root>/splits.json``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import kitti, nclt, oxford, vreloc
from .poses import interpolate_poses

__all__ = [
    "SensorSpec", "DatasetSpec", "RunPart", "ScanIndex", "DATASETS", "get_dataset", "SPLITS", "splits_from_json",
]

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SensorSpec:
    """A LiDAR as the projections see it.

    fov_up_deg / fov_down_deg: vertical field of view in a z-up frame (degrees); max_range: metres, the range that
    maps to 1 in the spherical image and the half-extent of the BEV image; z_up: False when the sensor frame has z
    pointing down (the points are turned into a z-up frame before projecting).
    """

    name: str
    fov_up_deg: float
    fov_down_deg: float
    max_range: float
    z_up: bool


#: Velodyne HDL-32E: 32 lasers from +10.67 to -30.67 degrees, up to 100 m.
HDL32E_OXFORD = SensorSpec("HDL-32E (Oxford velodyne_left, z down)", 10.67, -30.67, 100.0, z_up=False)
#: vReLoc's HDL-32E indoors: the room is about 4 x 5 m, so ranges are normalised by 20 m, not 100 m.
HDL32E_VRELOC = SensorSpec("HDL-32E (vReLoc, indoor, z up)", 10.67, -30.67, 20.0, z_up=True)
#: NCLT's HDL-32E; the NCLT sensor frames follow a z-down (NED-like) convention.
HDL32E_NCLT = SensorSpec("HDL-32E (NCLT, z down)", 10.67, -30.67, 100.0, z_up=False)
#: Velodyne HDL-64E of KITTI: 64 lasers from +2 to -24.8 degrees, up to 120 m; x forward, y left, z up.
HDL64E_KITTI = SensorSpec("HDL-64E (KITTI, z up)", 2.0, -24.8, 120.0, z_up=True)


@dataclass(frozen=True)
class RunPart:
    """Scans ``[floor(start * M), floor(stop * M))`` of a run of ``M`` scans in time order, or with ``scans =
    (first, stop)`` the scans whose frame number lies in ``[first, stop)`` (see ``ScanIndex.frames``)."""

    run: str
    start: float = 0.0
    stop: float = 1.0
    scans: tuple[int, int] | None = None

    def select(self, count: int) -> slice:
        return slice(math.floor(self.start * count), math.floor(self.stop * count))

    def rows(self, index: ScanIndex) -> np.ndarray:
        """The rows of ``index`` (a ScanIndex of this run) in this part, in time order; ``ValueError`` when a
        ``scans`` range holds none of the indexed scans."""
        count = len(index.timestamps)
        if self.scans is None:
            return np.arange(count)[self.select(count)]
        first, stop = self.scans
        frames = index.frame_numbers()
        rows = np.flatnonzero((frames >= first) & (frames < stop))
        if not len(rows):
            held = f"frames {frames[0]} .. {frames[-1]}" if count else "no scans"
            raise ValueError(f"run {self.run!r}: scans [{first}, {stop}) hold none of its indexed scans ({held})")
        return rows


@dataclass
class ScanIndex:
    """The scans of one run: ``timestamps (M,) int64``, scan ``paths``, sensor world ``poses (M, 4, 4)`` float64.

    ``read_scan(path) -> (N, 4+)`` reads one scan; ``notes`` records what the dataset's protocol leaves out (for
    example scans outside the ground-truth time range) so the preprocessing summary can report it; ``errors`` holds
    the bad files met while indexing as ``(path, error)`` (a missing or malformed pose file), each left out of
    the index. ``frames (M,)`` int64: each scan's frame number, what a ``RunPart.scans`` range selects (KITTI's
    ``NNNNNN``, which stays the scan's number when others are left out); None: the scans' positions ``0 .. M-1``.
    """

    run: str
    timestamps: np.ndarray
    paths: list[Path]
    poses: np.ndarray
    read_scan: Callable[[Path], np.ndarray]
    notes: list[str] = field(default_factory=list)
    errors: list[tuple[str, Exception]] = field(default_factory=list)
    frames: np.ndarray | None = None

    def frame_numbers(self) -> np.ndarray:
        """``frames``, or ``0 .. M-1`` when the dataset has no frame numbers of its own."""
        return np.arange(len(self.timestamps)) if self.frames is None else self.frames


@dataclass(frozen=True)
class DatasetSpec:
    """A dataset: its sensor, runs and splits, and ``index(root, run) -> ScanIndex``.

    train_runs / test_runs: run names under the root (None: the splits are read from ``<root>/splits.json``, see
    :func:`splits_from_json`). runs: the run names a ``splits.json`` may use (None: any). splits_help: what the
    error for a missing ``splits.json`` adds (where the file comes from, or what to write). check_root: called on
    the root before its splits are read; raises when the root is not one of this dataset's.
    normalise_translation: False keeps translations as they are (stats mean 0, std 1), as vReLoc's protocol does.
    """

    name: str
    sensor: SensorSpec
    index: Callable[[Path, str], ScanIndex]
    train_runs: tuple[str, ...] | None = None
    test_runs: tuple[str, ...] | None = None
    val_fraction: float = 0.1
    normalise_translation: bool = True
    description: str = ""
    runs: tuple[str, ...] | None = None
    splits_help: str = ""
    check_root: Callable[[Path], object] | None = None

    def splits(self, root) -> dict[str, tuple[RunPart, ...]]:
        """``{"train": ..., "val": ..., "test": ...}`` as run parts."""
        if self.train_runs is None:
            if self.check_root is not None:
                self.check_root(Path(root))
            return splits_from_json(Path(root) / "splits.json", self.runs, self.splits_help)
        cut = 1.0 - self.val_fraction
        return {
            "train": tuple(RunPart(r, 0.0, cut) for r in self.train_runs),
            "val": tuple(RunPart(r, cut, 1.0) for r in self.train_runs),
            "test": tuple(RunPart(r) for r in self.test_runs),
        }


_SPLITS_FORMAT = (
    "{'train': [entries], 'val': [entries], 'test': [entries]}, each entry a run name (the whole run) or "
    "{'run': name, 'scans': [first, stop]} (the scans with frame numbers first <= n < stop)"
)


def splits_from_json(
    path: Path, runs: tuple[str, ...] | None = None, missing_help: str = ""
) -> dict[str, tuple[RunPart, ...]]:
    """The splits of ``path`` (a ``splits.json``): ``{split: [entry, ...]}`` for each of train, val, test, an entry
    being a run name (``RunPart(run)``) or ``{"run": name, "scans": [first, stop]}`` (``RunPart(run, scans=(first,
    stop))``, ``0 <= first < stop``). ``runs``: the allowed run names (None: any); ``missing_help`` is added to the
    error for a missing file."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file" + (f" ({missing_help})" if missing_help else ""))
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, dict) or any(not isinstance(data.get(s), list) for s in SPLITS):
        raise ValueError(f"{path}: expected {_SPLITS_FORMAT}")
    return {s: tuple(_run_part(path, s, entry, runs) for entry in data[s]) for s in SPLITS}


def _run_part(path: Path, split: str, entry, runs: tuple[str, ...] | None) -> RunPart:
    """One entry of a ``splits.json`` split as a RunPart; ``ValueError`` naming the file and the entry."""
    if isinstance(entry, str):
        part = RunPart(entry)
    elif isinstance(entry, dict) and set(entry) == {"run", "scans"} and isinstance(entry["run"], str):
        scans = entry["scans"]
        if not (
            isinstance(scans, list) and len(scans) == 2 and all(type(v) is int for v in scans)
            and 0 <= scans[0] < scans[1]
        ):
            raise ValueError(f"{path}: {split!r} entry {entry}: 'scans' must be [first, stop] with 0 <= first < stop")
        part = RunPart(entry["run"], scans=(scans[0], scans[1]))
    else:
        raise ValueError(f"{path}: {split!r} entry {entry!r} is not a run name nor {{'run': name, 'scans': [first, "
                         f"stop]}}; expected {_SPLITS_FORMAT}")
    if runs is not None and part.run not in runs:
        raise ValueError(f"{path}: {split!r} names run {part.run!r}, not one of this dataset's runs {list(runs)}")
    return part


def _require_complete_simulation(root: Path) -> None:
    """A simulated root's ``simulation.json``, when present, must say the simulation completed."""
    sim = root / "simulation.json"
    if sim.is_file():
        try:
            complete = json.loads(sim.read_text()).get("complete", True)
        except (json.JSONDecodeError, AttributeError) as err:
            raise ValueError(f"{sim}: not a simulation settings object ({err})") from None
        if complete is not True:
            raise ValueError(f"{sim}: the simulation did not complete (\"complete\": {complete!r}); rerun it")


def resolve_run_dir(root, run: str) -> Path:
    """``<root>/<run>``, or the single ``<root>/<run>-*`` (Oxford's downloads append ``-radar-oxford-10k``)."""
    root = Path(root)
    exact = root / run
    if exact.is_dir():
        return exact
    matches = sorted(p for p in root.glob(f"{run}-*") if p.is_dir())
    if len(matches) == 1:
        return matches[0]
    if matches:
        raise ValueError(f"run {run!r} is ambiguous under {root}: {[m.name for m in matches]}")
    raise FileNotFoundError(f"{exact}: no such run directory")


def _index_oxford_layout(root, run: str) -> ScanIndex:
    """A run in the Oxford layout. Scans listed in the timestamps file but absent are left out of the index with
    one error per download chunk (the usual cause: that chunk's ``.tar`` was not unpacked into the root)."""
    run_dir = resolve_run_dir(root, run)
    track = oxford.lidar_track(run_dir, "velodyne_left", lenient=True)
    keep, paths, missing = [], [], {}
    for k, t in enumerate(track.timestamps):
        try:
            paths.append(oxford.scan_path(run_dir, t))
            keep.append(k)
        except FileNotFoundError:
            missing.setdefault(int(track.chunks[k]), []).append(int(t))
    errors = [(str(run_dir / "gps" / "ins.csv"), err) for err in track.errors]
    for chunk, stamps in missing.items():
        total = int((track.chunks == chunk).sum())
        errors.append((str(run_dir / "velodyne_left"), FileNotFoundError(
            f"{run_dir / 'velodyne_left'}: {len(stamps)} of the {total} scans of download chunk {chunk} are missing "
            f"(first: {stamps[0]}.bin / .png, listed in velodyne_left.timestamps): unpack every chunk of the run "
            f"into the same root"
        )))
    notes = [f"{run}: {note}" for note in track.notes]
    return ScanIndex(run, track.timestamps[keep], paths, track.poses[keep], oxford.read_scan, notes, errors)


def _index_vreloc(root, run: str) -> ScanIndex:
    frames, paths = vreloc.list_frames(resolve_run_dir(root, run))
    keep, poses, errors = [], [], []
    for i, p in enumerate(paths):
        try:
            poses.append(vreloc.read_pose(vreloc.pose_path(p)))
            keep.append(i)
        except (ValueError, FileNotFoundError) as err:
            errors.append((str(vreloc.pose_path(p)), err))
    if not keep:
        raise errors[0][1]
    return ScanIndex(run, frames[keep], [paths[i] for i in keep], np.stack(poses), vreloc.read_scan, errors=errors)


def _index_nclt(root, run: str) -> ScanIndex:
    session = resolve_run_dir(root, run)
    ts, paths = nclt.list_scans(session)
    gt_t, gt_poses, nan_rows = nclt.read_groundtruth(nclt.groundtruth_path(session))
    inside, poses = interpolate_poses(gt_t, gt_poses, ts)
    notes = []
    if nan_rows:
        notes.append(f"{run}: {nan_rows} ground-truth rows with NaN dropped")
    if (~inside).any():
        notes.append(f"{run}: {int((~inside).sum())} scans outside the ground-truth time range left out")
    return ScanIndex(run, ts[inside], [p for p, k in zip(paths, inside) if k], poses, nclt.read_velodyne_sync, notes)


def _index_kitti(root, run: str) -> ScanIndex:
    """A KITTI odometry sequence: scans, times and Velodyne poses (``kitti.sequence_track``, eq. K2); the frame
    numbers are kept, so a ``splits.json`` scan range names the same scans when some are left out."""
    track = kitti.sequence_track(root, run)
    errors = [(str(Path(root) / "sequences" / run / "velodyne"), err) for err in track.errors]
    return ScanIndex(run, track.timestamps, track.paths, track.poses, kitti.read_velodyne_bin, errors=errors,
                     frames=track.frames)


#: What to write when a KITTI root has no splits.json (the odometry benchmark publishes no pose-regression split).
KITTI_SPLITS_HELP = (
    "KITTI has no published pose-regression split: write one, e.g. {\"train\": [\"00\", \"02\"], \"val\": "
    "[\"05\"], \"test\": [\"06\"]}, an entry being a sequence 00-10 or {\"run\": \"00\", \"scans\": [first, "
    "stop]}; docs/data.md, \"KITTI\", has a within-sequence example"
)


OXFORD_TRAIN = ("2019-01-11-14-02-26", "2019-01-14-12-05-52", "2019-01-14-14-48-55", "2019-01-18-15-20-12")
OXFORD_TEST = ("2019-01-10-11-46-21", "2019-01-15-13-06-37", "2019-01-17-14-03-00", "2019-01-18-14-14-42")

DATASETS: dict[str, DatasetSpec] = {
    "oxford": DatasetSpec(
        "oxford",
        HDL32E_OXFORD,
        _index_oxford_layout,
        OXFORD_TRAIN,
        OXFORD_TEST,
        description="Oxford Radar RobotCar, velodyne_left; train Full-1..4 (first 90 %), val their last 10 %, "
        "test Full-6..9",
    ),
    "vreloc": DatasetSpec(
        "vreloc",
        HDL32E_VRELOC,
        _index_vreloc,
        ("seq-03", "seq-12", "seq-15", "seq-16"),
        ("seq-05", "seq-06", "seq-07", "seq-14"),
        normalise_translation=False,
        description="vReLoc; train seq 03/12/15/16 (first 90 %), val their last 10 %, test seq 05/06/07/14",
    ),
    "nclt": DatasetSpec(
        "nclt",
        HDL32E_NCLT,
        _index_nclt,
        ("2012-01-22", "2012-02-02", "2012-02-18", "2012-05-11"),
        ("2012-02-12", "2012-02-19", "2012-03-31", "2012-05-26"),
        description="NCLT; train 2012-01-22/02-02/02-18/05-11 (first 90 %), val their last 10 %, "
        "test 2012-02-12/02-19/03-31/05-26",
    ),
    "sim": DatasetSpec(
        "sim",
        HDL32E_OXFORD,
        _index_oxford_layout,
        description="the simulated city (hypliloc simulate): Oxford layout and sensor, splits from splits.json",
        splits_help="the simulated dataset's splits, written by hypliloc simulate",
        check_root=_require_complete_simulation,
    ),
    "kitti": DatasetSpec(
        "kitti",
        HDL64E_KITTI,
        _index_kitti,
        description="KITTI odometry, sequences 00-10 (those with ground-truth poses); splits from splits.json",
        runs=kitti.SEQUENCES,
        splits_help=KITTI_SPLITS_HELP,
        check_root=kitti.check_root,
    ),
}


def get_dataset(name: str) -> DatasetSpec:
    """The definition called ``name``; ``ValueError`` listing the known ones otherwise."""
    try:
        return DATASETS[name]
    except KeyError:
        raise ValueError(f"unknown dataset {name!r}; known: {sorted(DATASETS)}") from None
