"""Checks of the source files a build reads, where they are read, naming the file and the keyframe.

For a missing, empty, truncated or malformed file of the 1.4 million of a nuScenes download, the
devkit fails with a bare AssertionError or ValueError (or yields no points); these check first and
raise `SourceFileError` (exit 2) naming the file, the sample token and what was expected, so the
user can restore that one file; `build --skip-bad-frames` drops such a keyframe instead.

The readers (`read_lidar`, `read_radar`, `read_camera`) and the record checks (`check_annotation`,
`check_pose`, `check_can`: every numeric field a keyframe is built from) each name their file or
table and the keyframe, and --skip-bad-frames drops just the keyframes that read the bad one.
"""

from __future__ import annotations

import io
import math
import struct
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from moral_bench.errors import SourceFileError

LIDAR_POINT_BYTES = 20  # x, y, z, intensity, ring index: five float32 per point (devkit LidarPointCloud)
# A nuScenes radar .pcd header: these keywords on these lines (RadarPointCloud.from_file reads
# the header by line position, so a line out of place misreads every field after it).
RADAR_HEADER_LINES = (
    "#",
    "VERSION",
    "FIELDS",
    "SIZE",
    "TYPE",
    "COUNT",
    "WIDTH",
    "HEIGHT",
    "VIEWPOINT",
    "POINTS",
    "DATA",
)
RADAR_FIELDS = 18  # x y z dyn_prop id rcs vx vy vx_comp vy_comp is_quality_valid ambig_state .. vy_rms
_RADAR_HEADER_MAX_BYTES = 4096
_ANNOTATION_FIELDS = ("translation", "size", "rotation")


def _error(
    path: str | Path, sample_token: str | None, problem: str, fix: str | None = None
) -> SourceFileError:
    """The SourceFileError for `problem` of `path`: `<path> (sample <token>): <problem>; <fix>`."""
    where = f"{path}" + (f" (sample {sample_token})" if sample_token else "")
    advice = fix or "re-download or restore this file, or pass --skip-bad-frames to drop its keyframe"
    return SourceFileError(
        f"{where}: {problem}; {advice}", path=str(path), sample_token=sample_token, problem=problem
    )


def dataroot_relative(path: str, dataroot: str | Path) -> str:
    """`path` relative to the dataroot (POSIX) when it lies inside it, else as given: what the
    manifest and the source index store, no path of this machine."""
    inside = Path(path).is_relative_to(dataroot)
    return Path(path).relative_to(dataroot).as_posix() if inside else path


def _size(path: Path, sample_token: str | None, what: str) -> int:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise _error(path, sample_token, f"{what} file is missing") from None
    except OSError as exc:
        raise _error(path, sample_token, f"cannot read {what} file ({exc.strerror or exc})") from exc
    if not path.is_file():
        raise _error(path, sample_token, f"{what} path is not a file")
    if size == 0:
        raise _error(path, sample_token, f"{what} file is empty (0 bytes)")
    return size


def read_lidar(path: str | Path, sample_token: str | None) -> np.ndarray:
    """The (N, 5) little-endian float32 rows (x, y, z, intensity, ring; sensor frame) of a
    LIDAR_TOP .pcd.bin, as the devkit reads them, after checking that the file holds whole points.
    One read serves the points and the ring index (the devkit keeps 4 of the 5 columns)."""
    path = Path(path)
    size = _size(path, sample_token, "LiDAR")
    if size % LIDAR_POINT_BYTES:
        raise _error(
            path,
            sample_token,
            f"truncated or malformed LiDAR file: {size} bytes is not a whole number of "
            f"{LIDAR_POINT_BYTES}-byte points (5 float32 each)",
        )
    try:
        return np.fromfile(path, dtype="<f4").reshape(-1, LIDAR_POINT_BYTES // 4)
    except (OSError, ValueError) as exc:
        raise _error(path, sample_token, f"unreadable LiDAR file ({exc})") from exc


def _radar_header(path: Path, sample_token: str | None) -> tuple[int, int, int]:
    """(points, bytes per point, bytes of binary data) from a checked radar .pcd header."""
    raw = path.read_bytes()
    lines, offset = [], 0
    while len(lines) < len(RADAR_HEADER_LINES):
        end = raw.find(b"\n", offset, _RADAR_HEADER_MAX_BYTES)
        if end < 0:
            raise _error(
                path,
                sample_token,
                f"malformed radar header: {len(lines)} of {len(RADAR_HEADER_LINES)} header lines",
            )
        try:
            lines.append(raw[offset:end].decode("ascii").strip())
        except UnicodeDecodeError:
            raise _error(
                path, sample_token, f"malformed radar header: line {len(lines) + 1} is not text"
            ) from None
        offset = end + 1
    for number, (line, keyword) in enumerate(zip(lines, RADAR_HEADER_LINES, strict=True), start=1):
        if not line.startswith(keyword):
            raise _error(
                path,
                sample_token,
                f"malformed radar header: line {number} must start with {keyword!r}, got {line[:40]!r}",
            )
    fields = {k: lines[i].split()[1:] for i, k in enumerate(RADAR_HEADER_LINES) if k != "#"}
    try:
        sizes = [int(s) for s in fields["SIZE"]]
        width, height, points = int(fields["WIDTH"][0]), int(fields["HEIGHT"][0]), int(fields["POINTS"][0])
    except (ValueError, IndexError):
        raise _error(
            path, sample_token, "malformed radar header: SIZE/WIDTH/HEIGHT/POINTS must be integers"
        ) from None
    if {len(fields["FIELDS"]), len(sizes), len(fields["TYPE"])} != {RADAR_FIELDS}:
        raise _error(
            path,
            sample_token,
            f"malformed radar header: expected {RADAR_FIELDS} FIELDS, SIZE and TYPE entries",
        )
    if fields["DATA"] != ["binary"] or height != 1 or width < 1 or points != width:
        raise _error(
            path,
            sample_token,
            f"malformed radar header: expected DATA binary, HEIGHT 1 and POINTS = WIDTH >= 1, got "
            f"DATA {' '.join(fields['DATA'])}, HEIGHT {height}, WIDTH {width}, POINTS {points}",
        )
    return width, sum(sizes), len(raw) - offset


def read_radar(path: str | Path, sample_token: str | None, **filters):
    """The devkit RadarPointCloud of a RADAR_* .pcd, after checking its header and its points."""
    from nuscenes.utils.data_classes import RadarPointCloud

    path = Path(path)
    _size(path, sample_token, "radar")
    points, point_bytes, data_bytes = _radar_header(path, sample_token)
    if data_bytes < points * point_bytes:
        raise _error(
            path,
            sample_token,
            f"too few radar points: the header declares {points} points of {point_bytes} bytes "
            f"({points * point_bytes} bytes) but the file holds {data_bytes} bytes of data "
            f"({data_bytes // point_bytes} whole points)",
        )
    try:
        return RadarPointCloud.from_file(str(path), **filters)
    except (AssertionError, ValueError, IndexError, struct.error, UnicodeDecodeError) as exc:
        # The devkit also asserts that data remains after the last field (nuScenes files end
        # with one more byte); whatever else it finds wrong, name the file.
        raise _error(path, sample_token, f"unreadable radar file ({type(exc).__name__}: {exc})") from exc


def read_camera(path: str | Path, sample_token: str | None, channel: str) -> bytes:
    """The bytes of a camera JPEG as stored, after decoding them once: a zero-byte or truncated JPEG
    would otherwise be embedded and fail only when a user loads the row."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    _size(path, sample_token, f"{channel} image")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise _error(path, sample_token, f"cannot read {channel} image ({exc.strerror or exc})") from exc
    try:
        with Image.open(io.BytesIO(data)) as image:
            if image.format != "JPEG":
                raise _error(path, sample_token, f"{channel} image is {image.format}, expected a JPEG")
            # Decoded at 1/8 scale (libjpeg DCT scaling: 1.3 -> 0.4 ms per image): the
            # whole entropy-coded stream is still read and decoded, so a truncated or corrupt file
            # fails as it does at full size; only the inverse DCT is cheaper.
            image.draft(image.mode, (image.size[0] // 8, image.size[1] // 8))
            image.load()
    except (OSError, UnidentifiedImageError, ValueError, SyntaxError) as exc:
        raise _error(
            path, sample_token, f"{channel} image does not decode as a JPEG ({exc}); truncated or corrupt"
        ) from exc
    return data


def check_annotation(annotation: Mapping, table_path: str | Path, sample_token: str | None) -> None:
    """SourceFileError unless a sample_annotation's translation, size and rotation are finite and
    its size positive."""
    token = annotation.get("token")
    fix = "correct or remove this annotation, or pass --skip-bad-frames to drop its keyframe"
    for name in _ANNOTATION_FIELDS:
        values = annotation.get(name)
        if not _finite_numbers(values):
            raise _error(
                table_path,
                sample_token,
                f'annotation {token}: "{name}" must be finite numbers, got {values!r}',
                fix,
            )
    if any(v <= 0 for v in annotation["size"]):
        size = annotation["size"]
        problem = f'annotation {token}: "size" must be positive (width, length, height in m), got {size!r}'
        raise _error(table_path, sample_token, problem, fix)


def _finite_numbers(values, count: int | None = None) -> bool:
    """A list or tuple of `count` (any number when None) finite numbers, bool excluded."""
    return (
        isinstance(values, list | tuple)
        and (count is None or len(values) == count)
        and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values)
    )


def check_pose(record: Mapping, table_path: str | Path, sample_token: str | None, table: str) -> Mapping:
    """The ego_pose or calibrated_sensor record (`table` names which) when its translation and
    rotation quaternion are finite, the quaternion not all zeros; SourceFileError otherwise."""
    token = record.get("token")
    for name, count, what in (("translation", 3, "x, y, z in m"), ("rotation", 4, "a quaternion w, x, y, z")):
        values = record.get(name)
        if not _finite_numbers(values, count) or (name == "rotation" and not any(values)):
            raise _error(
                table_path,
                sample_token,
                f'{table} {token}: "{name}" must be {count} finite numbers ({what}'
                + ("; not all zero" if name == "rotation" else "")
                + f"), got {values!r}",
                fix="correct this record, or pass --skip-bad-frames to drop the keyframes that use it",
            )
    return record


def check_can(values: Mapping[str, float], path: str | Path, sample_token: str | None) -> None:
    """SourceFileError unless the CAN bus values a keyframe's telemetry is read from are finite."""
    for field, value in values.items():
        if not math.isfinite(value):
            raise _error(
                path,
                sample_token,
                f'CAN bus message field "{field}" is {value!r}, not a finite number',
                fix="correct or remove this message, or pass --skip-bad-frames to drop its keyframe",
            )
