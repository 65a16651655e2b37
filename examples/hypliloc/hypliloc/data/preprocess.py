"""Preprocessing cache: per scan a fixed-size point set and projection images; per split the poses; the stats.

Cache layout (``preprocess`` returns ``<base>/<dataset>-<config key>-<source key>``; ``<base>`` defaults to
``<root>/hypliloc_cache``; the config key is :meth:`PreprocessConfig.key`, the source key that of
:func:`source_identity`, so another setting or another dataset never shares a directory)::

    config.json          dataset, PreprocessConfig, source (:func:`source_identity`) and the root it was made from
    <run>/<ts>.npz       one scan: points (K, 3) float32 (sensor frame, metres);
                         sph (H, W) uint16 = round(65535 * min(r / max_range, 1)), 0 = empty (when projected);
                         bev (H', W') float32 heights in metres, 0 = empty (when projected)
    <split>.npz          run (M,) int32 index into manifest["runs"], timestamp (M,) int64, pose (M, 4, 4) float64,
                         targets t (M, 3) normalised translation and q (M, 3) log-quaternion (w >= 0) of the
                         rotation relative to rotation_ref, float64
    stats.json           translation mean and std (3 each) of the training split, and rotation_ref (w, x, y, z),
                         the reference of the rotation targets (PreprocessConfig.rotation_frame)
    manifest.json        runs, per-split counts, bad files skipped, and the protocol's notes

Every file is written atomically (:mod:`hypliloc.atomic`: a temporary file in the same directory, fsync'ed, renamed
over the file, the directory fsync'ed). A scan is finished when its ``.npz`` exists, so an interrupted run resumes
where it stopped.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import shlex
import sys
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from hypliloc import atomic

from .registry import DATASETS, SPLITS, DatasetSpec, ScanIndex, SensorSpec, get_dataset
from .poses import heading_gap_reference, rotation_target
from .projection import bev_projection, spherical_projection
from .sampling import farthest_point_sampling, random_sampling

__all__ = ["PreprocessConfig", "PRESETS", "cache_key", "source_identity", "preprocess", "command_for",
           "preprocess_scan", "translation_stats", "add_arguments", "run"]

#: Full scale of the uint16 range image stored in the cache.
SPH_SCALE = 65535
PROJECTIONS = ("sph", "bev", "sph+bev")
ROTATION_FRAMES = ("heading_gap", "world")


@dataclass(frozen=True)
class PreprocessConfig:
    """How each scan is turned into network inputs.

    num_points: points kept per scan, chosen by ``sampling`` ("fps": farthest point sampling from index
    ``fps_start``, as the published code; "random": uniform without replacement, seeded by ``seed``, run and time).
    fps_pool: with "fps", run the sampling over a uniform random subset of this many points of the scan (seeded as
    "random", starting from the subset's first point; ``fps_start`` is not used) instead of all of them; None (the
    published code's way) uses every point. FPS costs O(N k): on the simulator's 26,000-point scans a pool of 8192 makes it
    about 3x cheaper, and the 1024 points chosen cover the scan alike.
    projection: "sph" (spherical range image, eqs. 1-4), "bev" (height image, eq. 5) or "sph+bev".
    height, width: spherical image size; crop_bottom_half keeps rows ``[height // 2, height)`` (the published
    code's crop; the lower half of the field of view). fov_deg: ``(up, down)`` vertical field of view in degrees,
    None for the sensor's. max_range: metres mapped to 1 in the range image, None for the sensor's.
    bev_height, bev_width: BEV image size; bev_extent: half-width in metres covered by the BEV image in x and y
    (``x_max = y_max``), None for the sensor's max range.
    rotation_frame: what the rotation targets ``q`` are relative to. "heading_gap": the reference
    ``hypliloc.data.poses.heading_gap_reference`` of the training rotations, which puts the log-quaternion's cut
    (a half turn, where the target jumps sign) on the heading the training drives use least; "world": the world
    frame itself (the published code's target, cut at heading 180 deg). Stored in ``stats.json`` as
    ``rotation_ref``; the metrics are the same in either frame.
    """

    num_points: int = 4096
    sampling: str = "fps"
    fps_start: int = 0
    fps_pool: int | None = None
    seed: int = 0
    projection: str = "sph"
    height: int = 64
    width: int = 720
    crop_bottom_half: bool = False
    fov_deg: tuple[float, float] | None = None
    max_range: float | None = None
    bev_height: int = 256
    bev_width: int = 256
    bev_extent: float | None = None
    rotation_frame: str = "heading_gap"

    def __post_init__(self):
        if self.num_points < 1:
            raise ValueError(f"num_points must be positive; got {self.num_points}")
        if self.fps_pool is not None and self.fps_pool < self.num_points:
            raise ValueError(f"fps_pool must be None or >= num_points = {self.num_points}; got {self.fps_pool}")
        if self.sampling not in ("fps", "random"):
            raise ValueError(f"sampling must be 'fps' or 'random'; got {self.sampling!r}")
        if self.rotation_frame not in ROTATION_FRAMES:
            raise ValueError(f"rotation_frame must be one of {ROTATION_FRAMES}; got {self.rotation_frame!r}")
        if self.projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}; got {self.projection!r}")
        for name in ("height", "width", "bev_height", "bev_width"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive; got {getattr(self, name)}")
        if self.crop_bottom_half and self.height < 2:
            raise ValueError(f"crop_bottom_half needs height >= 2; got {self.height}")
        if self.fov_deg is not None:
            object.__setattr__(self, "fov_deg", tuple(float(v) for v in self.fov_deg))
            if len(self.fov_deg) != 2 or not self.fov_deg[0] > self.fov_deg[1]:
                raise ValueError(f"fov_deg must be (up, down) with up > down; got {self.fov_deg}")
        for name in ("max_range", "bev_extent"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be positive; got {value}")

    @property
    def projections(self) -> tuple[str, ...]:
        return tuple(self.projection.split("+"))

    @property
    def image_shape(self) -> tuple[int, int]:
        """Stored spherical image ``(H, W)`` after the optional crop."""
        return (self.height - self.height // 2 if self.crop_bottom_half else self.height, self.width)

    def key(self) -> str:
        """A short hash of every setting: the cache directory's suffix."""
        fields = dataclasses.asdict(self)
        # added later: caches made without them (the values that were implied) keep their keys
        if fields["fps_pool"] is None:
            del fields["fps_pool"]
        if fields["rotation_frame"] == "world":
            del fields["rotation_frame"]
        text = json.dumps(fields, sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:10]


#: Named settings, each the input of a model preset. "paper": 4096 FPS points and the 32 x 720 range image the paper's
#: network takes, its rows over the sensor's whole vertical field of view (what ``hypliloc train --dataset`` makes
#: for the ``paper`` model); "published": the bottom half of a 64 x 720 image over that field of view, our reading of
#: the authors' crop (it keeps only the downward-looking beams: see ``hypliloc.prepare.prepare_data``); "tiny": the
#: ``tiny`` model's 1024 points (uniform random sampling, as the ``tiny`` training preset asks: a fifth of FPS's cost
#: per scan) and 32 x 360 image.
PRESETS: dict[str, PreprocessConfig] = {
    "paper": PreprocessConfig(height=32),
    "published": PreprocessConfig(crop_bottom_half=True),
    "tiny": PreprocessConfig(num_points=1024, sampling="random", height=32, width=360, crop_bottom_half=False),
}


def cache_key(cache_dir) -> str:
    """A 12-hex-digit fingerprint of what a model trained on the cache ``cache_dir`` learned from.

    SHA-1 of the dataset name, the PreprocessConfig (``config.json``), the translation statistics
    (``stats.json``) and the training split's ``(run, timestamp)`` list (``train.npz``). It names the data, not where
    it lives: a copied or moved cache keeps its key; another root's data, setting or training set gets another.
    """
    cache_dir = Path(cache_dir)
    h = hashlib.sha1()
    identity = json.loads((cache_dir / "config.json").read_text())
    h.update(json.dumps({"dataset": identity["dataset"], "config": identity["config"]}, sort_keys=True).encode())
    h.update(json.dumps(json.loads((cache_dir / "stats.json").read_text()), sort_keys=True).encode())
    runs = json.loads((cache_dir / "manifest.json").read_text())["runs"]
    if (cache_dir / "train.npz").is_file():  # absent when only other splits were cached
        with np.load(cache_dir / "train.npz") as train:
            h.update(json.dumps([runs[i] for i in train["run"].tolist()]).encode())
            h.update(np.ascontiguousarray(train["timestamp"], dtype="<i8").tobytes())
    return h.hexdigest()[:12]


def preprocess_scan(points: np.ndarray, config: PreprocessConfig, sensor: SensorSpec, rng=None) -> dict:
    """Arrays cached for one scan ``points: (N, 3+)``: ``points (K, 3)`` float32, ``sph`` uint16, ``bev`` float32.

    ``rng`` (a numpy Generator) is needed only for random sampling and ``fps_pool``. The images use the whole scan,
    not the sample.
    """
    if config.sampling == "fps" and config.fps_pool is not None and len(points) > config.fps_pool:
        if rng is None:
            raise ValueError("fps_pool needs an rng")
        pool = random_sampling(points, config.fps_pool, rng)
        idx = pool[farthest_point_sampling(points[pool], config.num_points, start=0)]
    elif config.sampling == "fps":
        idx = farthest_point_sampling(points, config.num_points, start=config.fps_start)
    else:
        if rng is None:
            raise ValueError("random sampling needs an rng")
        idx = random_sampling(points, config.num_points, rng)
    out = {"points": np.ascontiguousarray(points[idx, :3], dtype=np.float32)}
    if "sph" in config.projections:
        up, down = config.fov_deg or (sensor.fov_up_deg, sensor.fov_down_deg)
        image = spherical_projection(
            points,
            config.height,
            config.width,
            fov_up_deg=up,
            fov_down_deg=down,
            max_range=config.max_range or sensor.max_range,
            z_up=sensor.z_up,
        )
        if config.crop_bottom_half:
            image = image[config.height // 2 :]
        out["sph"] = np.round(image * SPH_SCALE).astype(np.uint16)
    if "bev" in config.projections:
        extent = config.bev_extent or sensor.max_range
        out["bev"] = bev_projection(
            points, config.bev_height, config.bev_width, x_max=extent, y_max=extent, z_up=sensor.z_up
        )
    return out


def _scan_seed(seed: int, run: str, timestamp: int) -> list[int]:
    t = int(timestamp)
    return [seed, zlib.crc32(run.encode()), t & 0xFFFFFFFF, (t >> 32) & 0xFFFFFFFF]


def _process_scan(task) -> tuple[str, str | None, str | None]:
    """Worker: read, sample, project and save one scan. Returns ``(scan path, error type, message)``; the error
    fields are None when the scan was cached."""
    out_path, scan_path, read_scan, config, sensor, seed = task
    try:
        points = read_scan(scan_path)
    except (ValueError, OSError) as err:
        return str(scan_path), type(err).__name__, str(err)
    try:
        arrays = preprocess_scan(points, config, sensor, np.random.default_rng(seed))
    except ValueError as err:
        return str(scan_path), "ValueError", f"{scan_path}: {err}"
    # Errors while writing the cache are not bad input: they propagate.
    _replace_npz(out_path, arrays)
    return str(scan_path), None, None


def _replace_npz(path: Path, arrays: dict) -> None:
    """``np.savez(path, **arrays)``, atomically (:func:`hypliloc.atomic.write`): a process reading the cache
    meanwhile, such as a second training run on it, sees the old file or the new one, never half of one. Without
    an fsync of its own (``durable=False``): the manifest, written after :func:`hypliloc.atomic.sync_all`, is what
    declares the scans on disk."""
    atomic.write(path, lambda f: np.savez(f, **arrays), binary=True, durable=False)


def _raise(kind: str, message: str):
    raise (FileNotFoundError if kind == "FileNotFoundError" else ValueError)(message)


def translation_stats(spec: DatasetSpec, train_translations: np.ndarray) -> dict:
    """``{"mean": [3], "std": [3]}`` of the training translations ``(M, 3)`` (population std).

    A coordinate that varies by less than a micrometre (a flat simulated road) keeps std 1 so normalising never
    divides by zero; datasets that are not normalised (vReLoc) get mean 0 and std 1.
    """
    if not spec.normalise_translation:
        return {"mean": [0.0, 0.0, 0.0], "std": [1.0, 1.0, 1.0], "normalised": False}
    if len(train_translations) == 0:
        raise ValueError(f"{spec.name}: no training scans to compute translation statistics from")
    mean = train_translations.mean(axis=0)
    std = train_translations.std(axis=0)
    std = np.where(std > 1e-6, std, 1.0)
    return {"mean": mean.tolist(), "std": std.tolist(), "normalised": True}


def source_identity(indexes: dict[str, ScanIndex], unreadable: dict[str, str]) -> dict:
    """What identifies a dataset's raw data, whatever directory holds it: ``{"key", "runs"}``.

    ``runs``: per run of the splits, its scan count and first and last timestamp (``{"scans", "first", "last"}``),
    or ``{"unreadable": error type}`` for a run in ``unreadable`` (one that could not be indexed). ``key``: 8 hex
    digits of a SHA-1 over every run's name, timestamps, poses (to 1e-6) and scan file sizes (and the unreadable
    runs' names), the suffix of the cache directory. Moving or copying the raw data keeps it; another city (other
    routes, scans or runs) changes it.
    """
    h = hashlib.sha1()
    runs: dict[str, dict] = {}
    for run in sorted(set(indexes) | set(unreadable)):
        h.update(json.dumps(run).encode())
        if run in unreadable:
            runs[run] = {"unreadable": unreadable[run]}
            h.update(b"unreadable")
            continue
        index = indexes[run]
        stamps = np.ascontiguousarray(index.timestamps, dtype="<i8")
        h.update(stamps.tobytes())
        # rounded to 1e-6 (a micrometre): the readers' last bits may differ between CPUs' maths libraries
        h.update(np.ascontiguousarray(np.round(index.poses, 6) + 0.0, dtype="<f8").tobytes())
        h.update(np.asarray([os.stat(p).st_size for p in index.paths], dtype="<i8").tobytes())
        runs[run] = {"scans": len(stamps), "first": int(stamps[0]) if len(stamps) else None,
                     "last": int(stamps[-1]) if len(stamps) else None}
    return {"key": h.hexdigest()[:8], "runs": runs}


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _check_cache_identity(cache: Path, identity: dict) -> None:
    """Write ``cache/config.json`` (``identity``: dataset, root, config, source), or when it exists refuse one made
    from other inputs, naming each field that differs (``config.num_points``, ``source.runs.<run>.scans``, ...)
    with both values. The root is where the cache was first made from, not compared: the same data under another
    root is the same source."""
    path = cache / "config.json"
    identity = json.loads(json.dumps(identity))  # tuples -> lists, as they read back
    if path.is_file():
        existing = json.loads(path.read_text())
        have, want = (_flatten({k: v for k, v in d.items() if k != "root"}) for d in (existing, identity))
        absent = object()
        differ = [k for k in sorted(set(have) | set(want)) if have.get(k, absent) != want.get(k, absent)]
        if differ:
            def shown(d, k):
                return repr(d[k]) if k in d else "absent"

            fields = "; ".join(f"{k} {shown(have, k)} in the cache, {shown(want, k)} now" for k in differ)
            raise ValueError(f"{path}: this cache was made from other inputs ({fields}); use another --cache "
                             "directory")
    else:
        cache.mkdir(parents=True, exist_ok=True)
        atomic.write_text(path, json.dumps(identity, indent=2, sort_keys=True))


def _index_runs(spec: DatasetSpec, root: Path, parts: dict, needed: list[str], skip_bad: bool):
    """Index every run the splits name: ``(indexes, unreadable, skipped, notes)``.

    A run of a ``needed`` split that cannot be indexed, or holds bad files, raises unless ``skip_bad`` (then it is
    listed in ``skipped``, with each bad file); a run only the other splits name (left out by ``splits``) is indexed
    for :func:`source_identity` alone: its errors only mark it unreadable there."""
    wanted = set(p.run for s in needed for p in parts[s])
    indexes: dict[str, ScanIndex] = {}
    unreadable: dict[str, str] = {}
    skipped: list[dict] = []
    notes: list[str] = []
    for run in dict.fromkeys(p.run for s in SPLITS for p in parts[s]):
        try:
            index = spec.index(root, run)
        except (ValueError, FileNotFoundError) as err:
            if run in wanted and not skip_bad:
                raise
            unreadable[run] = type(err).__name__
            if run in wanted:
                skipped.append({"file": run, "reason": f"whole run left out: {err}"})
            continue
        indexes[run] = index
        if run not in wanted:
            continue
        for path, err in index.errors:
            if not skip_bad:
                raise err
            skipped.append({"file": path, "reason": str(err)})
        notes.extend(index.notes)
    return indexes, unreadable, skipped, notes


def preprocess(
    dataset: str,
    root,
    cache_dir=None,
    config: PreprocessConfig = PreprocessConfig(),
    splits=None,
    workers: int | None = None,
    skip_bad: bool = False,
    progress: bool = True,
) -> Path:
    """Cache ``dataset`` found under ``root`` and return the cache directory
    ``<cache_dir>/<dataset>-<config key>-<source key>`` (:meth:`PreprocessConfig.key`, :func:`source_identity`).

    splits: which of train / val / test to cache (default all; the statistics always come from the training
    split's poses). workers: processes (default all cores; 1 runs in this process). skip_bad: a bad file (truncated
    or corrupt scan, missing or malformed pose, wrong header or column count; a whole run when its pose files are
    bad) is left out, counted and listed in the summary and in manifest.json, instead of raising.
    Scans already cached are not recomputed.
    """
    spec = get_dataset(dataset)
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such dataset root directory")
    splits = tuple(SPLITS if splits is None else splits)
    for s in splits:
        if s not in SPLITS:
            raise ValueError(f"unknown split {s!r}; known: {SPLITS}")
    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"workers must be positive; got {workers}")
    parts = spec.splits(root)
    needed = [s for s in SPLITS if s in splits or s == "train"]
    runs = list(dict.fromkeys(p.run for s in needed for p in parts[s]))
    indexed, unreadable, skipped, notes = _index_runs(spec, root, parts, needed, skip_bad)
    indexes = {run: indexed[run] for run in runs if run in indexed}
    source = source_identity(indexed, unreadable)
    base = Path(cache_dir) if cache_dir is not None else root / "hypliloc_cache"
    cache = base / f"{dataset}-{config.key()}-{source['key']}"
    identity = {"dataset": dataset, "root": str(root.resolve()), "config": dataclasses.asdict(config), "source": source}
    _check_cache_identity(cache, identity)

    # Scans of the requested splits, each once.
    selected: dict[str, list[int]] = {}
    for s in splits:
        for part in parts[s]:
            if part.run in indexes:
                selected.setdefault(part.run, []).extend(part.rows(indexes[part.run]).tolist())
    tasks, already = [], 0
    for run, rows in selected.items():
        index = indexes[run]
        (cache / run).mkdir(parents=True, exist_ok=True)
        for stale in atomic.temporaries(cache / run):  # left by an interrupted run
            stale.unlink()
        for i in sorted(set(rows)):
            out = cache / run / f"{index.timestamps[i]}.npz"
            if out.is_file():
                already += 1
                continue
            tasks.append((out, index.paths[i], index.read_scan, config, spec.sensor,
                          _scan_seed(config.seed, run, index.timestamps[i])))

    before = len(skipped)
    _run_tasks(tasks, workers, skip_bad, progress, skipped, desc=f"preprocess {dataset}")
    done_now = len(tasks) - (len(skipped) - before)

    train_poses = _part_poses(parts["train"], indexes)
    stats = translation_stats(spec, train_poses[:, :3, 3])
    reference = heading_gap_reference(train_poses[:, :3, :3]) if config.rotation_frame == "heading_gap" else None
    stats["rotation_ref"] = [1.0, 0.0, 0.0, 0.0] if reference is None else reference.tolist()
    atomic.sync_all()  # the scans written above (durable=False) reach the disk before the files that declare them
    atomic.write_text(cache / "stats.json", json.dumps(stats, indent=2))
    counts = _write_splits(cache, parts, splits, indexes, runs, stats)
    manifest = {
        "dataset": dataset,
        "description": spec.description,
        "runs": runs,
        "splits": counts,
        "skipped": skipped,
        "notes": notes,
        "sensor": dataclasses.asdict(spec.sensor),
    }
    atomic.write_text(cache / "manifest.json", json.dumps(manifest, indent=2))
    _print_summary(dataset, cache, counts, done_now, already, skipped, notes)
    return cache


def _run_tasks(tasks, workers, skip_bad, progress, skipped, desc):
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc=desc, unit="scan", disable=not progress or not tasks, file=sys.stderr)

    def consume(results):
        for scan, kind, message in results:
            bar.update(1)
            if kind is None:
                continue
            if not skip_bad:
                _raise(kind, message)
            skipped.append({"file": scan, "reason": message})

    try:
        if workers == 1 or len(tasks) < 2:
            consume(map(_process_scan, tasks))
        else:
            with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
                try:
                    consume(pool.map(_process_scan, tasks, chunksize=max(1, min(32, len(tasks) // (4 * workers)))))
                except BaseException:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
    finally:
        bar.close()


def _part_poses(parts, indexes) -> np.ndarray:
    rows = [indexes[p.run].poses[p.rows(indexes[p.run])] for p in parts if p.run in indexes]
    return np.concatenate(rows) if rows else np.zeros((0, 4, 4))


def _write_splits(cache: Path, parts, splits, indexes, runs, stats: dict) -> dict:
    """Write ``<split>.npz`` for each requested split, listing only scans whose cache file exists, with the
    targets: ``t`` the normalised translation and ``q`` the log-quaternion (``w >= 0``) of the rotation relative to
    ``stats["rotation_ref"]``, both float64."""
    counts = {}
    for s in splits:
        run_ids, stamps, poses = [], [], []
        for part in parts[s]:
            index = indexes.get(part.run)
            if index is None:
                continue
            for i in part.rows(index):
                if (cache / part.run / f"{index.timestamps[i]}.npz").is_file():
                    run_ids.append(runs.index(part.run))
                    stamps.append(index.timestamps[i])
                    poses.append(index.poses[i])
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        _replace_npz(
            cache / f"{s}.npz",
            {
                "run": np.asarray(run_ids, dtype=np.int32),
                "timestamp": np.asarray(stamps, dtype=np.int64),
                "pose": poses,
                "t": (poses[:, :3, 3] - np.asarray(stats["mean"])) / np.asarray(stats["std"]),
                "q": rotation_target(poses[:, :3, :3], stats["rotation_ref"]) if len(poses) else np.zeros((0, 3)),
            },
        )
        counts[s] = len(stamps)
    return counts


def _print_summary(dataset, cache, counts, done_now, already, skipped, notes):
    total = ", ".join(f"{s} {n}" for s, n in counts.items())
    print(f"{dataset}: cached in {cache}: {total} scans ({done_now} processed now, {already} already cached)")
    for note in notes:
        print(f"  note: {note}")
    if skipped:
        print(f"  skipped {len(skipped)} bad file(s):")
        for item in skipped[:20]:
            print(f"    {item['reason']}")
        if len(skipped) > 20:
            print(f"    ... and {len(skipped) - 20} more (all listed in {cache / 'manifest.json'})")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``hypliloc preprocess`` flags (defaults from the chosen ``--preset``, ``tiny`` when none is given: the
    input of the ``tiny`` model that ``hypliloc train`` trains when it is given no preset either)."""
    parser.add_argument("--dataset", required=True, choices=sorted(DATASETS), help="dataset definition")
    parser.add_argument("--root", required=True, type=Path, help="directory holding the dataset's runs")
    parser.add_argument("--cache", type=Path, default=None, help="cache base directory (default ROOT/hypliloc_cache)")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="tiny",
                        help="settings to start from (default: tiny, the input of hypliloc train's default tiny model: "
                             "1024 random points, 32 x 360 image; paper: 4096 FPS points, 32 x 720, for the paper "
                             "model)")
    parser.add_argument("--num-points", type=int, help="points per scan (tiny: 1024, paper: 4096)")
    parser.add_argument("--sampling", choices=("fps", "random"), help="farthest point or uniform random sampling")
    parser.add_argument("--projection", choices=PROJECTIONS, help="image(s) to cache")
    parser.add_argument("--height", type=int, help="spherical image rows (tiny and paper: 32)")
    parser.add_argument("--width", type=int, help="spherical image columns (tiny: 360, paper: 720)")
    parser.add_argument("--crop-bottom-half", action="store_true", default=None, help="keep the lower half rows")
    parser.add_argument("--fov", type=float, nargs=2, metavar=("UP", "DOWN"), help="vertical field of view, degrees")
    parser.add_argument("--max-range", type=float, help="metres mapped to 1 in the range image")
    parser.add_argument("--bev-height", type=int, help="BEV image rows")
    parser.add_argument("--bev-width", type=int, help="BEV image columns")
    parser.add_argument("--bev-extent", type=float, help="BEV half-width in metres")
    parser.add_argument("--seed", type=int, help="seed of random sampling")
    parser.add_argument("--rotation-frame", choices=ROTATION_FRAMES,
                        help="rotation targets relative to the heading-gap reference (default) or the world frame")
    parser.add_argument("--splits", nargs="+", choices=SPLITS, help="splits to cache (default all)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    parser.add_argument("--skip-bad", action="store_true", help="skip and count bad files instead of stopping")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


_FLAG_FIELDS = {
    "num_points": "num_points", "sampling": "sampling", "projection": "projection", "height": "height",
    "width": "width", "crop_bottom_half": "crop_bottom_half", "fov": "fov_deg", "max_range": "max_range",
    "bev_height": "bev_height", "bev_width": "bev_width", "bev_extent": "bev_extent", "seed": "seed",
    "rotation_frame": "rotation_frame",
}  # fmt: skip


def config_from_args(args: argparse.Namespace) -> PreprocessConfig:
    """The preset named by ``args.preset`` with every flag that was given replacing its field."""
    changes = {f: getattr(args, a) for a, f in _FLAG_FIELDS.items() if getattr(args, a, None) is not None}
    return dataclasses.replace(PRESETS[args.preset], **changes)


def command_for(config: PreprocessConfig, dataset: str, root, cache_base=None) -> str | None:
    """The ``hypliloc preprocess`` command line that makes a cache of ``config`` from ``root``: the preset that
    needs the fewest flags, and one flag per field that differs from it; ``--cache cache_base`` when that is not the
    default ``<root>/hypliloc_cache``. None when no preset's difference can be given as flags (``fps_start`` and
    ``fps_pool`` have none, and none sets a field back to None or ``crop_bottom_half`` to false)."""
    flag_of = {f: a for a, f in _FLAG_FIELDS.items()}
    best = None
    for name, preset in PRESETS.items():
        flags: list[str] | None = []
        for f in dataclasses.fields(PreprocessConfig):
            value = getattr(config, f.name)
            if value == getattr(preset, f.name):
                continue
            if f.name not in flag_of or value is None or value is False:
                flags = None
                break
            flags.append("--" + flag_of[f.name].replace("_", "-"))
            if value is not True:  # a switch takes no value
                flags += map(str, value) if isinstance(value, tuple) else [str(value)]
        if flags is not None and (best is None or len(flags) < len(best[1])):
            best = (name, flags)
    if best is None:
        return None
    words = ["hypliloc", "preprocess", "--dataset", dataset, "--root", str(root)]
    if cache_base is not None and Path(cache_base).resolve() != (Path(root) / "hypliloc_cache").resolve():
        words += ["--cache", str(cache_base)]
    return shlex.join([*words, "--preset", best[0], *best[1]])


def run(args: argparse.Namespace) -> int:
    preprocess(
        args.dataset,
        args.root,
        cache_dir=args.cache,
        config=config_from_args(args),
        splits=args.splits,
        workers=args.workers,
        skip_bad=args.skip_bad,
        progress=not args.no_progress,
    )
    return 0
