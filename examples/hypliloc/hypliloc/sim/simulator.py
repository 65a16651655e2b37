"""``hypliloc simulate``: a LiDAR simulator that writes runs in the Oxford Radar RobotCar layout.

A procedural city (:mod:`hypliloc.sim.city`) is driven several times along a loop that covers it
(:mod:`hypliloc.sim.routes`) by a car carrying a spinning 32-beam HDL-32E-like sensor whose rays are cast
exactly against the scene (:mod:`hypliloc.sim.raycast`). Each run is written as Oxford writes one::

    <root>/<run>/velodyne_left/<unix-us>.bin   float32, planar (4, N): all x, all y, all z, all intensity (0..255)
    <root>/<run>/velodyne_left.timestamps      "<unix-us> 1" per scan
    <root>/<run>/gps/ins.csv                   the Oxford INS header; 50 Hz, from before the first scan to after the last
    <root>/splits.json                         {"train": [...], "val": [...], "test": [...]}
    <root>/simulation.json                     every setting, the seed, the frames; "complete": true once finished

so :func:`hypliloc.data.oxford.lidar_poses` reads it like a real run.

Frames. World: local north-east-down (x north, y east, z down, ground at z = 0), written with a UTM-like offset
(``SimConfig.origin_northing`` / ``origin_easting``, ground at ``down = origin_down``). Vehicle: x forward, y right,
z down, its origin ``vehicle_height`` above the ground, yaw = heading, no roll or pitch (a flat city). Sensor and INS:
placed in the vehicle frame by the published Oxford extrinsics (``EXTRINSICS``), so the reader's chain
``T_world_ins(t) inv(T_ins) T_velodyne_left`` gives back the sensor pose the rays were cast from. Sensor frame as
Oxford's velodyne_left: z down; a laser at elevation ``e`` (positive below the horizon) and azimuth ``a`` measures the
point ``(r cos e sin a, -r cos e cos a, r sin e - 0.090805)`` (the lasers fire 0.090805 m above the frame origin).

Sensor model: beams linearly spaced over the HDL-32E's -30.67 .. +10.67 deg (above the horizon is positive in that
quote, so here ``e`` runs from -10.67 to +30.67 deg), one column per ``azimuth_res_deg``, each scan one instantaneous
revolution (no motion distortion). A return is kept when the exact hit lies within ``[min_range, max_range]``; its
range gets Gaussian noise (``range_noise``), is quantised to 2 mm, and survives a random dropout (``dropout``).
Intensity = ``255 * clip(albedo * (0.25 + 0.75 cos_inc) * exp(N(0, 0.1^2)), 0, 1)``, rounded, with ``cos_inc`` the
cosine between the ray and the surface normal. Rays that hit nothing are absent.

Determinism: every random draw comes from a stream keyed by ``(seed, purpose, run, scan)``, so the same seed and
config give the same bytes in every file whatever the number of workers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hypliloc.data.oxford import BASE_TO_FIRE_HEIGHT, EXTRINSICS, INS_HEADER, RANGE_RESOLUTION
from hypliloc.data.poses import rpy_from_rotation, se3_from_xyzrpy
from hypliloc.memory import keep_freed_memory
from hypliloc.sim.city import City, CityConfig, build_city, parked_cars
from hypliloc.sim.raycast import Scene, cast_scan
from hypliloc.sim.routes import Drive, LoopPath, serpentine_cycle

__all__ = [
    "SensorConfig",
    "SimConfig",
    "PRESETS",
    "simulate",
    "sensor_directions",
    "simulate_scan",
    "add_arguments",
    "run",
]

#: Range quantum of the written scans (m), as the Oxford raw format's.
RANGE_QUANTUM = RANGE_RESOLUTION
#: Names the generator's version: change it whenever the same config would give other files, so a finished
#: simulation made by older code is not taken for a current one.
FORMAT = "hypliloc-sim/1"
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class SensorConfig:
    """The spinning LiDAR (angles in degrees, lengths in metres)."""

    beams: int = 32
    elevation_min_deg: float = -30.67  #: lowest beam, HDL-32E convention (positive above the horizon)
    elevation_max_deg: float = 10.67
    azimuth_res_deg: float = 0.4  #: must divide 360
    min_range: float = 1.0
    max_range: float = 80.0
    range_noise: float = 0.02  #: standard deviation of the Gaussian range noise
    dropout: float = 0.07  #: probability that a return is lost

    def __post_init__(self):
        if self.beams < 1:
            raise ValueError(f"beams must be >= 1; got {self.beams}")
        if not -90 < self.elevation_min_deg <= self.elevation_max_deg < 90:
            raise ValueError(f"need -90 < elevation_min_deg <= elevation_max_deg < 90; got "
                             f"{self.elevation_min_deg}, {self.elevation_max_deg}")
        cols = 360.0 / self.azimuth_res_deg if self.azimuth_res_deg > 0 else 0.0
        if not self.azimuth_res_deg > 0 or abs(cols - round(cols)) > 1e-6:
            raise ValueError(f"azimuth_res_deg must be positive and divide 360; got {self.azimuth_res_deg}")
        if not 0 < self.min_range < self.max_range:
            raise ValueError(f"need 0 < min_range < max_range; got {self.min_range}, {self.max_range}")
        if self.range_noise < 0 or not 0 <= self.dropout < 1:
            raise ValueError(f"need range_noise >= 0 and 0 <= dropout < 1; got {self.range_noise}, {self.dropout}")

    @property
    def columns(self) -> int:
        return int(round(360.0 / self.azimuth_res_deg))


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulation depends on; ``simulation.json`` stores it (see ``PRESETS``)."""

    seed: int = 0
    city: CityConfig = field(default_factory=CityConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    #: number of train, val and test runs, and the time between written scans (the sensor spins at 20 Hz; one in
    #: 10 is kept). 16 training runs at 0.5 s (7569 scans): the tiny model trained on as many samples reached 26 % of
    #: the constant pose's test error where 8 runs at 1 s (1907 scans) stayed at 32 % (docs/hypliloc.md, "The demo")
    runs: tuple[int, int, int] = (16, 1, 2)
    laps: float = 1.0  #: loops driven per run
    scan_interval_s: float = 0.5
    ins_rate_hz: float = 50.0
    ins_margin_s: float = 1.0  #: INS samples start this long before the first scan and end after the last
    speed: tuple[float, float] = (7.0, 11.0)  #: range of a run's mean speed, m/s
    speed_variation: tuple[float, float] = (0.05, 0.2)
    lane_offset: tuple[float, float] = (1.6, 2.9)  #: range of a run's distance left of the centreline, m
    wander: tuple[float, float] = (0.05, 0.4)  #: range of a run's sideways wander amplitude, m
    turn_radius: float = 8.0
    parking_occupancy: tuple[float, float] = (0.3, 0.7)  #: range of a run's share of occupied parking slots
    dropout_scale: tuple[float, float] = (0.7, 1.3)  #: a run's dropout = sensor.dropout times a draw from this
    alternate_directions: bool = True  #: odd-numbered runs of each split drive the loop backwards
    vehicle_height: float = 1.75  #: vehicle frame origin above the ground (the sensor ends up about 2 m up)
    origin_northing: float = 5735000.0
    origin_easting: float = 620000.0
    origin_down: float = -110.0  #: the ground's "down" coordinate
    origin_latlon: tuple[float, float] = (51.7519, -1.2578)  #: latitude, longitude of the origin (approximate)
    utm_zone: str = "30U"
    start_unix_s: int = 1547110800  #: 2019-01-10 09:00 UTC; run k starts k days later, at a random hour

    def __post_init__(self):
        if len(self.runs) != 3 or min(self.runs) < 0 or self.runs[0] < 1:
            raise ValueError(f"runs must be (train >= 1, val >= 0, test >= 0); got {self.runs}")
        if not self.laps > 0 or not self.scan_interval_s > 0 or not self.ins_rate_hz > 0:
            raise ValueError(f"laps, scan_interval_s and ins_rate_hz must be positive; got "
                             f"{self.laps}, {self.scan_interval_s}, {self.ins_rate_hz}")
        if self.scan_interval_s * self.ins_rate_hz < 1:
            raise ValueError(f"the INS ({self.ins_rate_hz} Hz) must sample faster than the scans "
                             f"(one per {self.scan_interval_s} s)")
        for name in ("speed", "speed_variation", "lane_offset", "wander", "parking_occupancy", "dropout_scale"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name} must be (min, max) with min <= max; got {(lo, hi)}")

    @classmethod
    def default(cls) -> "SimConfig":
        """The embedded default dataset (the field defaults): see ``PRESETS``."""
        return PRESETS["default"]

    @classmethod
    def tiny(cls) -> "SimConfig":
        """A handful of scans in a one-block city, for tests."""
        return PRESETS["tiny"]

    def to_dict(self) -> dict:
        """A JSON-ready dict (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, d: dict) -> "SimConfig":
        """The inverse of :meth:`to_dict` (e.g. the ``config`` of a ``simulation.json``)."""
        d = dict(d)
        city = CityConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("city").items()})
        sensor = SensorConfig(**d.pop("sensor"))
        return cls(city=city, sensor=sensor, **{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


PRESETS: dict[str, SimConfig] = {
    # About 490 x 450 m; the loop through the inner 6 x 5 crossings is about 2.1 km; 9045 scans in 19 runs.
    "default": SimConfig(),
    # One block ringed by streets; a few scans per run, for tests.
    "tiny": SimConfig(
        city=CityConfig(blocks=(3, 3), block_pitch=(45.0, 55.0), node_jitter=2.0),
        sensor=SensorConfig(azimuth_res_deg=2.0, max_range=40.0),
        runs=(2, 1, 1),
        laps=0.4,
        scan_interval_s=2.0,
        speed=(9.0, 11.0),
    ),
    # Between the two: a 4 x 4 block city, 4 training runs of one lap, a scan every 0.5 s.
    "small": SimConfig(
        city=CityConfig(blocks=(4, 4)),
        runs=(4, 1, 1),
        scan_interval_s=0.5,
    ),
}


# ---------------------------------------------------------------------------------------------------- geometry


def sensor_directions(sensor: SensorConfig) -> np.ndarray:
    """Unit ray directions ``(A, E, 3)`` in the sensor frame: column ``j`` at azimuth ``a = j * res``, beam ``i`` at
    (downward-positive) elevation ``e_i``: ``(cos e sin a, -cos e cos a, sin e)``."""
    elev = np.radians(-np.linspace(sensor.elevation_max_deg, sensor.elevation_min_deg, sensor.beams))
    az = np.radians(sensor.azimuth_res_deg) * np.arange(sensor.columns)
    ce, se = np.cos(elev)[None, :], np.sin(elev)[None, :]
    return np.stack([ce * np.sin(az)[:, None], -ce * np.cos(az)[:, None], np.broadcast_to(se, (len(az), len(elev)))],
                    -1)


def _vehicle_poses(drive: Drive, t: np.ndarray, height: float) -> np.ndarray:
    """``T_world_vehicle: (len(t), 4, 4)`` in the local NED world at run times ``t`` (seconds)."""
    xy, yaw = drive.planar_pose(t)
    zeros = np.zeros_like(yaw)
    return se3_from_xyzrpy(xy[:, 0], xy[:, 1], zeros - height, zeros, zeros, yaw)


def simulate_scan(scene: Scene, sensor: SensorConfig, T_world_sensor: np.ndarray, rng: np.random.Generator,
                  dropout: float | None = None) -> np.ndarray:
    """One revolution from the sensor pose ``T_world_sensor: (4, 4)`` -> points ``(4, N)`` float32 in the sensor
    frame (x, y, z, intensity), beam-major order (like the Oxford SDK's flattened 32 x N image)."""
    d_s = sensor_directions(sensor)
    R, t = T_world_sensor[:3, :3], T_world_sensor[:3, 3]
    o_s = np.array([0.0, 0.0, -BASE_TO_FIRE_HEIGHT])
    hit, cos_inc, albedo = cast_scan(scene, R @ o_s + t, d_s @ R.T, np.radians(sensor.azimuth_res_deg),
                                     sensor.max_range)
    # Beam-major: (E, A).
    hit, cos_inc, albedo, d_s = hit.T, cos_inc.T, albedo.T, d_s.transpose(1, 0, 2)
    r = hit + rng.normal(0.0, sensor.range_noise, size=hit.shape)
    r = np.round(r / RANGE_QUANTUM) * RANGE_QUANTUM
    keep = np.isfinite(hit) & (hit >= sensor.min_range) & (hit <= sensor.max_range)
    keep &= (r > sensor.min_range) & (r <= sensor.max_range)
    keep &= rng.random(hit.shape) >= (sensor.dropout if dropout is None else dropout)
    gain = np.exp(rng.normal(0.0, 0.1, size=hit.shape))
    intensity = np.round(255.0 * np.clip(albedo * (0.25 + 0.75 * cos_inc) * gain, 0.0, 1.0))
    p = o_s + np.where(keep, r, 0.0)[..., None] * d_s
    return np.stack([p[..., 0][keep], p[..., 1][keep], p[..., 2][keep], intensity[keep]]).astype("<f4")


# ---------------------------------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class _Run:
    name: str
    index: int
    drive: Drive
    cars: np.ndarray
    dropout: float
    epoch_us: int
    scan_times_us: np.ndarray
    info: dict


def _route_vertices(city: City) -> np.ndarray:
    """The loop's crossings: a serpentine cycle over the grid without its border lines (both odd: drop a column)."""
    inner = city.nodes[1:-1, 1:-1]
    rows, cols = inner.shape[:2]
    if rows < 2 or cols < 2:
        inner = city.nodes
        rows, cols = inner.shape[:2]
    if rows % 2 and cols % 2:
        inner, cols = inner[:, :-1], cols - 1
    return np.array([inner[r, c] for r, c in serpentine_cycle(rows, cols)])


def _run_names(config: SimConfig) -> list[tuple[str, str, int]]:
    """``(name, split, number within split)`` of every run, train first."""
    return [(f"sim-{split}-{k + 1:02d}", split, k) for split, n in zip(SPLITS, config.runs) for k in range(n)]


def _plan_runs(config: SimConfig, city: City) -> list[_Run]:
    vertices = _route_vertices(city)
    runs = []
    for index, (name, split, k) in enumerate(_run_names(config)):
        rng = np.random.default_rng([config.seed, 2, index])
        backwards = config.alternate_directions and k % 2 == 1
        lane = float(rng.uniform(*config.lane_offset))
        path = LoopPath.from_polygon(vertices[::-1] if backwards else vertices, lane, config.turn_radius)
        drive = Drive(path, start=float(rng.uniform(0, path.length)), speed=float(rng.uniform(*config.speed)),
                      speed_variation=float(rng.uniform(*config.speed_variation)),
                      speed_period=float(rng.uniform(30.0, 90.0)), speed_phase=float(rng.uniform(0, 2 * np.pi)),
                      wander=float(rng.uniform(*config.wander)), wander_wavelength=float(rng.uniform(120.0, 300.0)),
                      wander_phase=float(rng.uniform(0, 2 * np.pi)))
        occupancy = float(rng.uniform(*config.parking_occupancy))
        dropout = float(min(config.sensor.dropout * rng.uniform(*config.dropout_scale), 0.95))
        epoch_us = (config.start_unix_s + 86400 * index + int(rng.integers(0, 8 * 3600))) * 1_000_000
        duration = drive.time_for_laps(config.laps)
        n_scans = max(1, int(np.floor(duration / config.scan_interval_s)))
        # A random phase within one INS period, so scan times fall between INS samples as on the real car.
        phase = float(rng.uniform(0.0, 1.0 / config.ins_rate_hz))
        offsets = config.ins_margin_s + phase + config.scan_interval_s * np.arange(n_scans)
        scan_times = epoch_us + np.round(offsets * 1e6).astype(np.int64)
        cars = parked_cars(city, np.random.default_rng([config.seed, 3, index]), occupancy)
        info = {"split": split, "direction": "backward" if backwards else "forward", "lane_offset_m": lane,
                "mean_speed_mps": drive.speed, "start_m": drive.start, "loop_length_m": path.length,
                "parking_occupancy": occupancy, "parked_cars": len(cars) // 2, "dropout": dropout,
                "scans": n_scans}
        runs.append(_Run(name, index, drive, cars, dropout, epoch_us, scan_times, info))
    return runs


def _extrinsic(name: str) -> np.ndarray:
    return se3_from_xyzrpy(*EXTRINSICS[name])


def _sensor_pose(config: SimConfig, run: _Run, t_us) -> np.ndarray:
    """``T_world_sensor: (M, 4, 4)`` in the LOCAL world at microsecond timestamps ``t_us``."""
    t = (np.asarray(t_us, dtype=np.int64) - run.epoch_us) / 1e6
    return _vehicle_poses(run.drive, np.atleast_1d(t), config.vehicle_height) @ _extrinsic("velodyne_left")


def _ins_table(config: SimConfig, run: _Run) -> str:
    """The text of ``gps/ins.csv``: INS poses at ``ins_rate_hz`` covering the scans with ``ins_margin_s`` to spare."""
    t_end = (run.scan_times_us[-1] - run.epoch_us) / 1e6 + config.ins_margin_s
    n = int(np.ceil(t_end * config.ins_rate_hz)) + 1
    t_us = run.epoch_us + np.round(np.arange(n) * 1e6 / config.ins_rate_hz).astype(np.int64)
    t = (t_us - run.epoch_us) / 1e6
    T_ins = _vehicle_poses(run.drive, t, config.vehicle_height) @ _extrinsic("ins")
    dt = 1e-3
    vel = (_vehicle_poses(run.drive, t + dt, config.vehicle_height) @ _extrinsic("ins"))[:, :3, 3]
    vel = (vel - (_vehicle_poses(run.drive, t - dt, config.vehicle_height) @ _extrinsic("ins"))[:, :3, 3]) / (2 * dt)
    rpy = rpy_from_rotation(T_ins[:, :3, :3])
    north = T_ins[:, 0, 3] + config.origin_northing
    east = T_ins[:, 1, 3] + config.origin_easting
    down = T_ins[:, 2, 3] + config.origin_down
    lat0, lon0 = config.origin_latlon
    lat = lat0 + (north - config.origin_northing) / 111_320.0
    lon = lon0 + (east - config.origin_easting) / (111_320.0 * np.cos(np.radians(lat0)))
    lines = [",".join(INS_HEADER)]
    for k in range(n):
        lines.append(
            f"{t_us[k]},INS_SOLUTION_GOOD,{lat[k]:.9f},{lon[k]:.9f},{-down[k]:.6f},{north[k]:.6f},{east[k]:.6f},"
            f"{down[k]:.6f},{config.utm_zone},{vel[k, 0]:.6f},{vel[k, 1]:.6f},{vel[k, 2]:.6f},"
            f"{rpy[k, 0]:.10f},{rpy[k, 1]:.10f},{rpy[k, 2]:.10f}")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------------- workers

_WORKER: dict = {}


def _init_worker(config: SimConfig, city: City, runs: list[_Run], root: Path) -> None:
    # The ray casting's numpy temporaries are reused instead of faulted in afresh (hypliloc.memory: about half
    # of a scan's time on the project's VMs). On the one-process path this sets the caller's malloc thresholds.
    keep_freed_memory()
    _WORKER.clear()
    _WORKER.update(config=config, city=city, runs=runs, root=root, scenes={})


def _scan_job(job: tuple[int, int]) -> int:
    """Simulate and write scan ``k`` of run ``r``; returns the number of points."""
    r, k = job
    config, runs = _WORKER["config"], _WORKER["runs"]
    run = runs[r]
    scenes = _WORKER["scenes"]
    if r not in scenes:
        scenes[r] = _WORKER["city"].scene.with_boxes(run.cars)
    ts = int(run.scan_times_us[k])
    rng = np.random.default_rng([config.seed, 1, run.index, k])
    points = simulate_scan(scenes[r], config.sensor, _sensor_pose(config, run, ts)[0], rng, run.dropout)
    points.tofile(_WORKER["root"] / run.name / "velodyne_left" / f"{ts}.bin")
    return points.shape[1]


# ---------------------------------------------------------------------------------------------------- driver


def _finished(root: Path, config: SimConfig) -> bool:
    """Whether ``root`` holds a complete simulation made with ``config`` (every listed scan present)."""
    meta = root / "simulation.json"
    try:
        data = json.loads(meta.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    if data.get("format") != FORMAT or not data.get("complete") or data.get("config") != config.to_dict():
        return False
    for name in data.get("runs", {}):
        stamps = root / name / "velodyne_left.timestamps"
        if not stamps.is_file():
            return False
        expected = {f"{line.split()[0]}.bin" for line in stamps.read_text().splitlines() if line.strip()}
        if not expected <= set(os.listdir(root / name / "velodyne_left")):
            return False
    return True


def _prepare_root(root: Path, overwrite: bool) -> None:
    if root.exists() and not root.is_dir():
        raise ValueError(f"output {root} exists and is not a directory")
    if root.is_dir() and any(root.iterdir()):
        if not overwrite:
            what = ("an unfinished simulation or one with other settings" if (root / "simulation.json").is_file()
                    else "other files")
            raise ValueError(f"output directory {root} is not empty: it holds {what} "
                             "(pass overwrite=True / --overwrite to replace it)")
        if not (root / "simulation.json").is_file():
            raise ValueError(f"refusing to overwrite {root}: it holds no simulation.json, so it is not a simulator "
                             "output; remove it yourself")
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)


def _metadata(config: SimConfig, city: City, runs: list[_Run], complete: bool) -> dict:
    return {
        "format": FORMAT,
        "complete": complete,
        "config": config.to_dict(),
        "world_frame": "north-east-down (x north, y east, z down); written as UTM-like northing/easting/down = local "
                       "coordinates plus origin_northing/origin_easting/origin_down; the ground is down = origin_down",
        "vehicle_frame": "x forward, y right, z down; origin vehicle_height above the ground; yaw = heading",
        "sensor_frame": "Oxford velodyne_left: z down; point = (r cos e sin a, -r cos e cos a, r sin e - 0.090805) "
                        "for azimuth a and elevation e positive below the horizon; intensity 0..255",
        "sensor_model": {
            "elevations_deg_down_positive": [float(x) for x in -np.linspace(
                config.sensor.elevation_max_deg, config.sensor.elevation_min_deg, config.sensor.beams)],
            "columns": config.sensor.columns,
            "range_quantum_m": RANGE_QUANTUM,
            "base_to_fire_height_m": BASE_TO_FIRE_HEIGHT,
            "intensity": "255 * clip(albedo * (0.25 + 0.75 cos_incidence) * exp(N(0, 0.1^2)), 0, 1), rounded",
            "scan": "one instantaneous revolution per timestamp (no motion distortion)",
        },
        "extrinsics": {k: list(EXTRINSICS[k]) for k in ("velodyne_left", "ins")},
        "pose_chain": "T_world_velodyne_left(t) = T_world_ins(t) @ inv(T(ins)) @ T(velodyne_left)",
        "city": city.summary(),
        "runs": {run.name: run.info for run in runs},
    }


def simulate(root, config: SimConfig | None = None, workers: int | None = None, progress: bool = True,
             overwrite: bool = False) -> Path:
    """Simulate the city and all runs of ``config`` into ``root``; returns ``root`` as a ``Path``.

    If ``root`` already holds a complete simulation with the same config, nothing is redone. A non-empty ``root``
    is otherwise an error unless ``overwrite`` (and then it must be an earlier simulator output). ``workers``
    processes (default and cap: ``os.cpu_count()``) share the scans; each keeps its freed memory for reuse
    (:func:`hypliloc.memory.keep_freed_memory`), and with one worker that is this process.
    """
    config = SimConfig.default() if config is None else config
    root = Path(root)
    if root.is_dir() and _finished(root, config):
        return root
    _prepare_root(root, overwrite)
    cpus = os.cpu_count() or 1
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1; got {workers}")
    workers = min(workers or cpus, cpus)

    city = build_city(config.city, config.seed)
    runs = _plan_runs(config, city)
    (root / "simulation.json").write_text(json.dumps(_metadata(config, city, runs, False), indent=2) + "\n")
    for run in runs:
        (root / run.name / "velodyne_left").mkdir(parents=True)
        (root / run.name / "gps").mkdir()
        (root / run.name / "gps" / "ins.csv").write_text(_ins_table(config, run))
        (root / run.name / "velodyne_left.timestamps").write_text("".join(f"{t} 1\n" for t in run.scan_times_us))

    jobs = [(r, k) for r, run in enumerate(runs) for k in range(len(run.scan_times_us))]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="simulate", unit="scan")
    init = (config, city, runs, root)
    if workers == 1 or len(jobs) < 2:
        _init_worker(*init)
        for job in jobs:
            _scan_job(job)
            if bar:
                bar.update()
        _WORKER.clear()
    else:
        ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
        with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=init) as pool:
            for _ in pool.imap_unordered(_scan_job, jobs, chunksize=4):
                if bar:
                    bar.update()
            pool.close()
            pool.join()
    if bar:
        bar.close()
    splits = {split: [name for name, s, _ in _run_names(config) if s == split] for split in SPLITS}
    (root / "splits.json").write_text(json.dumps(splits, indent=2) + "\n")
    (root / "simulation.json").write_text(json.dumps(_metadata(config, city, runs, True), indent=2) + "\n")
    return root


# ---------------------------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``hypliloc simulate``."""
    parser.add_argument("--out", default="data/sim", help="output directory (default: data/sim)")
    parser.add_argument("--preset", default="default", choices=sorted(PRESETS), help="named configuration")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: the preset's, 0)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    parser.add_argument("--azimuth-res", type=float, default=None, help="azimuth resolution in degrees")
    parser.add_argument("--max-range", type=float, default=None, help="maximum range in metres")
    parser.add_argument("--runs", type=int, nargs=3, metavar=("TRAIN", "VAL", "TEST"), default=None,
                        help="number of training, validation and test runs (default: the preset's)")
    parser.add_argument("--scan-interval", type=float, default=None, metavar="S",
                        help="seconds between written scans (default: the preset's; smaller = denser)")
    parser.add_argument("--blocks", type=int, nargs=2, metavar=("NORTH", "EAST"), default=None,
                        help="city blocks along north and east (default: the preset's)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier simulation in --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> SimConfig:
    """The preset with the command line's overrides."""
    config = PRESETS[args.preset]
    sensor = {}
    if args.azimuth_res is not None:
        sensor["azimuth_res_deg"] = args.azimuth_res
    if args.max_range is not None:
        sensor["max_range"] = args.max_range
    if sensor:
        config = dataclasses.replace(config, sensor=dataclasses.replace(config.sensor, **sensor))
    if args.seed is not None:
        config = dataclasses.replace(config, seed=args.seed)
    if getattr(args, "blocks", None) is not None:
        config = dataclasses.replace(config, city=dataclasses.replace(config.city, blocks=tuple(args.blocks)))
    size = {"runs": tuple(args.runs) if getattr(args, "runs", None) else None,
            "scan_interval_s": getattr(args, "scan_interval", None)}
    size = {k: v for k, v in size.items() if v is not None}
    return dataclasses.replace(config, **size) if size else config


def run(args: argparse.Namespace) -> int:
    """Run ``hypliloc simulate``; prints where the data went and how long it took."""
    config = config_from_args(args)
    root = Path(args.out)
    if root.is_dir() and _finished(root, config):
        print(f"{root}: already holds a finished simulation with these settings; nothing to do")
        return 0
    start = time.perf_counter()
    simulate(root, config, workers=args.workers, progress=not args.no_progress, overwrite=args.overwrite)
    seconds = time.perf_counter() - start
    meta = json.loads((root / "simulation.json").read_text())
    scans = sum(r["scans"] for r in meta["runs"].values())
    print(f"{root}: {len(meta['runs'])} runs, {scans} scans in {seconds:.1f} s ({scans / seconds:.1f} scans/s)")
    return 0
