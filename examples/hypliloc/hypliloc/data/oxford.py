"""Oxford Radar RobotCar readers: Velodyne HDL-32E scans (binary and raw PNG), INS poses, extrinsics.

Run layout (one directory per run, e.g. ``2019-01-11-14-02-26-radar-oxford-10k/``)::

    velodyne_left/<unix-us>.bin     planar float32 (4, N): x, y, z, intensity (sensor frame, z down)
    velodyne_left/<unix-us>.png     or the raw scan: 8-bit grey image, 106 x N (decoded by read_velodyne_raw)
    velodyne_left.timestamps        one line per scan: "<unix-us> <chunk>"
    gps/ins.csv                     INS solution, header INS_HEADER
    extrinsics/<sensor>.txt         optional; "x y z roll pitch yaw" (the published values are built in)

Poses: the INS pose ``T_world_ins(t)`` is ``se3(northing, easting, down, roll, pitch, yaw)``; the LiDAR's world pose
is ``T_world_ins(t) @ inv(T_ins) @ T_sensor`` where ``T_ins`` and ``T_sensor`` are the extrinsics (both given in the
vehicle's reference frame).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from .poses import interpolate_poses, se3_from_xyzrpy
from .scanio import existing_file, parse_number_rows, read_planar_float32, read_text_lines

__all__ = [
    "INS_HEADER",
    "EXTRINSICS",
    "HDL32E_ELEVATIONS",
    "read_velodyne_bin",
    "read_velodyne_raw",
    "decode_velodyne_raw",
    "raw_to_pointcloud",
    "read_timestamps",
    "read_ins",
    "read_extrinsics",
    "lidar_poses",
    "sensor_in_ins",
    "scan_path",
]

INS_HEADER = (
    "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
    "velocity_north,velocity_east,velocity_down,roll,pitch,yaw"
).split(",")

#: Published extrinsics (x, y, z, roll, pitch, yaw) of each sensor in the vehicle reference frame.
EXTRINSICS: dict[str, tuple[float, ...]] = {
    "velodyne_left": (-0.60072, -0.34077, -0.26837, -0.0053948, -0.041998, -3.1337),
    "velodyne_right": (-0.61153, 0.55676, -0.27023, 0.0027052, -0.041999, -3.1357),
    "ins": (-1.7132, 0.1181, 1.1948, -0.0125, 0.0400, 0.0050),
}

#: Elevation of each of the 32 lasers (radians, positive = below the horizon since z points down), the SDK's table.
HDL32E_ELEVATIONS = np.array(
    [-0.1862, -0.1628, -0.1396, -0.1164, -0.0930, -0.0698, -0.0466, -0.0232, 0.0, 0.0232, 0.0466, 0.0698,
     0.0930, 0.1164, 0.1396, 0.1628, 0.1862, 0.2094, 0.2327, 0.2560, 0.2793, 0.3025, 0.3259, 0.3491,
     0.3723, 0.3957, 0.4189, 0.4421, 0.4655, 0.4887, 0.5119, 0.5353]
)  # fmt: skip
#: Metres per unit of the raw range, minimum valid range (m), laser-to-base height (m), radians per azimuth unit.
RANGE_RESOLUTION = 0.002
MIN_RANGE = 1.0
BASE_TO_FIRE_HEIGHT = 0.090805
AZIMUTH_RESOLUTION = 2 * np.pi / 36000
#: Rows of the raw PNG: intensities [0, 32), ranges [32, 96), azimuths [96, 98), timestamps [98, 106).
RAW_ROWS = 106

# Columns of ins.csv used for the pose.
_TIMESTAMP, _NORTHING, _EASTING, _DOWN, _ROLL, _PITCH, _YAW = 0, 5, 6, 7, 12, 13, 14


def read_velodyne_bin(path) -> np.ndarray:
    """A binary scan ``<ts>.bin`` -> ``(N, 4)`` float32 (x, y, z, intensity); the file is planar ``(4, N)``."""
    return read_planar_float32(path)


def _bytes_as(rows: np.ndarray, dtype: str) -> np.ndarray:
    """Reinterpret each column of ``rows: (k, N)`` uint8 as one or more little-endian values -> ``(m, N)``."""
    return np.ascontiguousarray(rows.T).view(dtype).T


def decode_velodyne_raw(image: np.ndarray, path="<image>"):
    """Split a raw scan image ``(106, N)`` uint8 into its fields.

    Returns ``ranges (32, N)`` float64 metres (raw uint16 * 0.002), ``intensities (32, N)`` uint8,
    ``azimuths (1, N)`` float64 radians (raw uint16 * 2 pi / 36000) and ``timestamps (1, N)`` int64 (per column).
    Multi-byte fields are stored column-wise: the column's bytes, read in order, are little-endian integers.
    """
    if image.dtype != np.uint8 or image.ndim != 2 or image.shape[0] != RAW_ROWS:
        raise ValueError(
            f"{path}: not a raw Velodyne scan: expected an 8-bit grey image with {RAW_ROWS} rows, "
            f"got {image.dtype} of shape {image.shape}"
        )
    intensities = image[:32]
    ranges = _bytes_as(image[32:96], "<u2").astype(np.float64) * RANGE_RESOLUTION
    azimuths = _bytes_as(image[96:98], "<u2").astype(np.float64) * AZIMUTH_RESOLUTION
    timestamps = _bytes_as(image[98:106], "<i8")
    return ranges, intensities, azimuths, timestamps


def raw_to_pointcloud(ranges: np.ndarray, intensities: np.ndarray, azimuths: np.ndarray) -> np.ndarray:
    """Points ``(M, 4)`` float32 from decoded raw fields, laser-major order, keeping ranges above 1 m.

    With laser elevation ``e`` and azimuth ``a``: ``z = r sin e - 0.090805``, ``x = r cos e sin a``,
    ``y = -r cos e cos a`` (x forward, y right, z down).
    """
    elev = HDL32E_ELEVATIONS[:, None]
    valid = ranges > MIN_RANGE
    z = np.sin(elev) * ranges - BASE_TO_FIRE_HEIGHT
    xy = np.cos(elev) * ranges
    x = np.sin(azimuths) * xy
    y = -np.cos(azimuths) * xy
    cols = [x[valid], y[valid], z[valid], intensities[valid].astype(np.float64)]
    return np.stack(cols, axis=-1).astype(np.float32)


def read_velodyne_raw(path) -> np.ndarray:
    """A raw scan ``<ts>.png`` -> ``(N, 4)`` float32 (x, y, z, intensity), converted with the SDK's constants."""
    path = existing_file(path)
    try:
        with Image.open(path) as im:
            mode = im.mode
            image = np.asarray(im)
    except (UnidentifiedImageError, OSError, SyntaxError) as err:
        raise ValueError(f"{path}: corrupt or unreadable PNG ({err})") from None
    if mode != "L":
        raise ValueError(f"{path}: not a raw Velodyne scan: image mode {mode!r}, expected 8-bit grey 'L'")
    points = raw_to_pointcloud(*decode_velodyne_raw(image, path)[:3])
    if len(points) == 0:
        raise ValueError(f"{path}: raw scan has no return above {MIN_RANGE} m")
    return points


def read_timestamps(path) -> np.ndarray:
    """``<sensor>.timestamps`` -> ``(M,)`` int64 microseconds, in file order, each once (the chunk column is checked,
    unused)."""
    lines = read_text_lines(path)
    out = []
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != 2:
            raise ValueError(f"{path}: line {n}: expected '<timestamp> <chunk>', got {line.strip()!r}")
        try:
            out.append(int(fields[0]))
            int(fields[1])
        except ValueError:
            raise ValueError(f"{path}: line {n}: not an integer in {line.strip()!r}") from None
    if not out:
        raise ValueError(f"{path}: no timestamps")
    out = np.asarray(out, dtype=np.int64)
    values, counts = np.unique(out, return_counts=True)
    if (counts > 1).any():
        raise ValueError(f"{path}: timestamp {values[counts > 1][0]} is listed {counts[counts > 1][0]} times")
    return out


def read_ins(path) -> tuple[np.ndarray, np.ndarray]:
    """``gps/ins.csv`` -> ``(timestamps (M,) int64, poses (M, 4, 4) float64)`` of the INS in the world (UTM, NED).

    The header must be exactly ``INS_HEADER``; every row must have its 15 columns.
    """
    lines = read_text_lines(path)
    if not lines or lines[0].strip().split(",") != INS_HEADER:
        got = lines[0].strip() if lines else "<empty file>"
        raise ValueError(f"{path}: wrong header: expected {','.join(INS_HEADER)!r}, got {got!r}")
    ts, values = [], []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.strip().split(",")
        if len(fields) != len(INS_HEADER):
            raise ValueError(f"{path}: line {n}: expected {len(INS_HEADER)} columns, got {len(fields)}")
        try:
            ts.append(int(fields[_TIMESTAMP]))
            values.append([float(fields[i]) for i in (_NORTHING, _EASTING, _DOWN, _ROLL, _PITCH, _YAW)])
        except ValueError:
            raise ValueError(f"{path}: line {n}: not a number in {line.strip()!r}") from None
    if not ts:
        raise ValueError(f"{path}: no INS rows")
    v = np.asarray(values)
    if not np.isfinite(v).all():
        row = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
        raise ValueError(f"{path}: non-finite pose value in data row {row + 1}")
    ts = np.asarray(ts, dtype=np.int64)
    if np.any(np.diff(ts) <= 0):
        row = int(np.flatnonzero(np.diff(ts) <= 0)[0]) + 1
        raise ValueError(f"{path}: timestamps must increase; data row {row + 1} ({ts[row]}) follows {ts[row - 1]}")
    return ts, se3_from_xyzrpy(*v.T)


def read_extrinsics(path) -> np.ndarray:
    """``extrinsics/<sensor>.txt`` (one line ``x y z roll pitch yaw``) -> ``(4, 4)`` float64."""
    rows = parse_number_rows(path, read_text_lines(path), 6)
    if len(rows) != 1:
        raise ValueError(f"{path}: expected one line 'x y z roll pitch yaw', got {len(rows)} lines")
    return se3_from_xyzrpy(*rows[0])


def _extrinsic(name: str, extrinsics_dir) -> np.ndarray:
    if extrinsics_dir is not None:
        return read_extrinsics(Path(extrinsics_dir) / f"{name}.txt")
    if name not in EXTRINSICS:
        raise ValueError(f"no built-in extrinsics for sensor {name!r}; known: {sorted(EXTRINSICS)}")
    return se3_from_xyzrpy(*EXTRINSICS[name])


def sensor_in_ins(sensor="velodyne_left", extrinsics_dir=None) -> np.ndarray:
    """``T_ins_sensor = inv(T_ins) @ T_sensor`` ``(4, 4)``: the sensor's pose in the INS frame.

    A LiDAR world pose is ``T_world_ins @ T_ins_sensor``; a writer of ins.csv (the simulator) inverts it:
    ``T_world_ins = T_world_lidar @ inv(T_ins_sensor)``.
    """
    return np.linalg.inv(_extrinsic("ins", extrinsics_dir)) @ _extrinsic(sensor, extrinsics_dir)


def lidar_poses_and_dropped(run_dir, sensor="velodyne_left", extrinsics_dir=None):
    """As :func:`lidar_poses`, plus the number of listed scans dropped for lying outside the INS time range."""
    run_dir = Path(run_dir)
    scan_ts = read_timestamps(run_dir / f"{sensor}.timestamps")
    ins_ts, ins_poses = read_ins(run_dir / "gps" / "ins.csv")
    if len(ins_ts) < 2:
        raise ValueError(f"{run_dir / 'gps' / 'ins.csv'}: need at least two INS rows to interpolate")
    inside, T_world_ins = interpolate_poses(ins_ts, ins_poses, scan_ts)
    return scan_ts[inside], T_world_ins @ sensor_in_ins(sensor, extrinsics_dir), int((~inside).sum())


def lidar_poses(run_dir, sensor="velodyne_left", extrinsics_dir=None) -> tuple[np.ndarray, np.ndarray]:
    """World poses of the LiDAR at every scan of ``<sensor>.timestamps`` inside the INS time range, in file order.

    Returns ``(timestamps (M,) int64, poses (M, 4, 4) float64)``. The INS pose is interpolated at each scan time,
    linearly in position and by slerp in rotation with the fraction ``(t - t0) / (t1 - t0)`` (a real division), then
    composed with ``inv(T_ins) @ T_sensor``. ``extrinsics_dir`` (holding ``ins.txt`` and ``<sensor>.txt``) overrides
    the built-in published extrinsics.
    """
    ts, poses, _ = lidar_poses_and_dropped(run_dir, sensor, extrinsics_dir)
    return ts, poses


def scan_path(run_dir, timestamp: int, sensor="velodyne_left") -> Path:
    """The scan file of ``timestamp``: ``<sensor>/<ts>.bin`` if present, else the raw ``<sensor>/<ts>.png``."""
    base = Path(run_dir) / sensor / str(int(timestamp))
    binary = base.with_suffix(".bin")
    if binary.is_file():
        return binary
    raw = base.with_suffix(".png")
    if raw.is_file():
        return raw
    raise FileNotFoundError(f"{binary}: no such file (nor {raw.name}): scan listed in {sensor}.timestamps")


def read_scan(path) -> np.ndarray:
    """Either scan format, by suffix: ``.bin`` -> :func:`read_velodyne_bin`, ``.png`` -> :func:`read_velodyne_raw`."""
    path = Path(path)
    if path.suffix == ".png":
        return read_velodyne_raw(path)
    return read_velodyne_bin(path)
