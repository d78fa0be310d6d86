"""A keyframe's parts, from source records to the ego frame: one definition that both readers of
a source use, the devkit's (builders/extract.py) and the index's (builders/source_index.py), so the
two give equal Frames. A record is what the nuScenes tables hold (`translation` and `rotation`
lists); everything returned is in the ego frame of the keyframe's LIDAR_TOP pose (x forward, y
left, z up; metres, m/s).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping
from itertools import repeat
from pathlib import Path
from typing import NamedTuple

import numpy as np

from moral_bench.builders import source_checks
from moral_bench.errors import DatasetError
from moral_bench.records import Frame, Object, RadarDetection, Telemetry

# Renault Zoe geometry, for the steering estimate of the ego_pose fallback (bicycle model).
ZOE_WHEELBASE_M = 2.588
ZOE_STEERING_RATIO = 16.0  # steering-wheel angle / road-wheel angle
CAN_MAX_GAP_S = 0.5  # a CAN message farther than this from the keyframe is not used


def quat(elements):
    """The pyquaternion Quaternion of (w, x, y, z) elements, as the devkit builds it."""
    from pyquaternion import Quaternion

    return Quaternion(elements)


def yaw_of(q) -> float:
    m = q.rotation_matrix
    return math.atan2(m[1, 0], m[0, 0])


class EgoFrame(NamedTuple):
    """The keyframe's LIDAR_TOP ego pose, as every transform into the ego frame reads it."""

    q: object  # the pose rotation (pyquaternion Quaternion)
    t: np.ndarray  # (3,) translation, global frame
    r_inv: np.ndarray  # (3, 3) inverse rotation: global -> ego axes


def ego_frame(pose: Mapping) -> EgoFrame:
    """The EgoFrame of a (checked) ego_pose record."""
    q = quat(pose["rotation"])
    return EgoFrame(q, np.array(pose["translation"], dtype=np.float64), q.inverse.rotation_matrix)


def pose_tuple(pose: Mapping) -> tuple[float, ...]:
    """`Frame.ego_pose`: (x, y, z, qw, qx, qy, qz) of an ego_pose record."""
    return tuple(float(v) for v in (*pose["translation"], *pose["rotation"]))


def lidar_points(rows: np.ndarray, cs: Mapping) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3) float32 in the ego frame, ring index (N,) int16) from the (N, 5) rows of a
    LIDAR_TOP file (source_checks.read_lidar) and its calibrated_sensor record."""
    rot = quat(cs["rotation"]).rotation_matrix
    # (3, N) C-ordered layout (rows[:, :3].T is a strided view; a plain astype would keep that
    # layout and cost 3x): the product and the float32 rounding run over contiguous rows,
    # then one transposing copy gives the (N, 3) C-ordered array, the same values as the
    # (N, 3) product
    xyz = np.ascontiguousarray(rows[:, :3].T, dtype=np.float64)
    pts = (rot @ xyz + np.array(cs["translation"])[:, None]).astype(np.float32)
    return np.ascontiguousarray(pts.T), rows[:, 4].astype(np.int16)


def radar_detections(
    channel: str, p: np.ndarray, cs: Mapping, radar_pose: Mapping, ego: EgoFrame
) -> list[RadarDetection]:
    """The RadarDetections of one RADAR_* keyframe file: `p` its (18, n) points (every detection
    kept), `cs` its calibrated_sensor record, `radar_pose` the ego_pose at the radar's time."""
    if p.shape[1] == 0:
        return []
    # sensor -> ego at the radar's time -> global -> ego at the keyframe (LIDAR_TOP) time.
    r_pose = quat(radar_pose["rotation"]).rotation_matrix
    rot = ego.r_inv @ r_pose @ quat(cs["rotation"]).rotation_matrix
    shift = ego.r_inv @ (r_pose @ np.array(cs["translation"]) + np.array(radar_pose["translation"]) - ego.t)
    xyz = rot @ p[0:3] + shift[:, None]
    vel = rot @ np.vstack([p[8], p[9], np.zeros(p.shape[1])])  # velocities rotate, never translate
    # whole rows to Python numbers at once (tolist gives what float() / int() of each
    # element gives), one RadarDetection per column, fields in declaration order
    return list(
        map(
            RadarDetection,
            repeat(channel),
            xyz[0].tolist(),
            xyz[1].tolist(),
            vel[0].tolist(),
            vel[1].tolist(),
            map(int, p[3].tolist()),  # dyn_prop
            map(int, p[14].tolist()),  # invalid_state
            map(int, p[11].tolist()),  # ambig_state
            map(int, p[15].tolist()),  # pdh0
        )
    )


class Box(NamedTuple):
    """An annotation's box in the global frame, as the devkit's `get_box` holds it."""

    center: np.ndarray  # (3,)
    wlh: np.ndarray  # (3,) width, length, height
    rotation_matrix: np.ndarray  # (3, 3)


def annotation_object(
    ann: Mapping, box: Box, velocity: np.ndarray, ego: EgoFrame, ego_speed: float
) -> Object:
    """The Object of one sample_annotation (`ann`: its fields, visibility the bin as an int, 0 when
    none) from its global box and velocity (NaN where no neighbour annotation gives one)."""
    # Box.translate(-t_ego) then Box.rotate(q_ego.inverse), with the rotation as a matrix
    # (pyquaternion's per-box rotate costs more than the rest of the object): the box's
    # full rotation in the ego frame, the ego pose's pitch and roll included, which the
    # point-in-box counts use (SPEC section 1, v1.2)
    centre = ego.r_inv @ (box.center - ego.t)
    rot = ego.r_inv @ box.rotation_matrix
    vel = np.where(np.isfinite(velocity), velocity, 0.0)  # no neighbour annotation: no velocity known
    v_ego = ego.r_inv @ vel
    w, length, h = (float(v) for v in box.wlh)
    return Object.create(
        ego_speed=ego_speed,
        token=ann["token"],
        instance_token=ann["instance_token"],
        category=ann["category_name"],
        x=float(centre[0]),
        y=float(centre[1]),
        z=float(centre[2]),
        width=w,
        length=length,
        height=h,
        yaw=math.atan2(rot[1, 0], rot[0, 0]),
        vx=float(v_ego[0]),
        vy=float(v_ego[1]),
        num_lidar_pts=int(ann["num_lidar_pts"]),
        num_radar_pts=int(ann["num_radar_pts"]),
        visibility=int(ann["visibility"]),
        rotation=tuple(rot.ravel().tolist()),
    )


def visibility_bin(token: str) -> int:
    """A sample_annotation's visibility_token as the bin 1..4 (0 when empty)."""
    return int(token) if token else 0


class CanScene:
    """CAN bus pose and steering messages of one scene as sorted arrays (or None when absent)."""

    def __init__(self, can, scene_name: str):
        self.pose = self.steer = None
        if can is None:
            return
        try:
            pose = can.get_messages(scene_name, "pose", print_warnings=False)
            steer = can.get_messages(scene_name, "steeranglefeedback", print_warnings=False)
        except Exception:  # blacklisted scene, missing file or malformed messages: fall back
            return
        if not pose or not steer:
            return
        self.pose = (
            np.array([m["utime"] for m in pose], dtype=np.int64),
            np.array([m["vel"][0] for m in pose], dtype=np.float64),
            np.array([m["rotation_rate"][2] for m in pose], dtype=np.float64),
        )
        self.steer = (
            np.array([m["utime"] for m in steer], dtype=np.int64),
            np.array([m["value"] for m in steer], dtype=np.float64),
        )

    @staticmethod
    def nearest(utime: np.ndarray, ts: int) -> int | None:
        """Index of the message nearest `ts`, or None when it is farther than CAN_MAX_GAP_S."""
        i = int(np.searchsorted(utime, ts))
        best = min((j for j in (i - 1, i) if 0 <= j < len(utime)), key=lambda j: abs(int(utime[j]) - ts))
        return best if abs(int(utime[best]) - ts) <= CAN_MAX_GAP_S * 1e6 else None

    def telemetry(self, ts: int, heading_deg: float) -> Telemetry | None:
        if self.pose is None:
            return None
        i = self.nearest(self.pose[0], ts)
        j = self.nearest(self.steer[0], ts)
        if i is None or j is None:
            return None
        return Telemetry(
            speed_mps=float(self.pose[1][i]),
            yaw_rate_rps=float(self.pose[2][i]),
            steering_deg=math.degrees(float(self.steer[1][j])),
            heading_deg=heading_deg,
            source="can_bus",
        )


class CanBus:
    """A dataroot's CAN bus: the devkit's NuScenesCanBus (opened at first use; None without a
    can_bus/ folder) and the messages of the scene read last."""

    def __init__(self, dataroot: Path):
        self.dataroot = Path(dataroot)
        self._api = self._scene = None
        self._opened = False

    def telemetry(self, scene_name: str, sample_token: str, ts: int, heading: float) -> Telemetry | None:
        """The CAN bus telemetry of a keyframe at `ts`, None when the scene has none near it; a NaN
        in the message read names the CAN bus file and the keyframe (SourceFileError)."""
        if not self._opened:
            self._opened = True
            if (self.dataroot / "can_bus").is_dir():
                from nuscenes.can_bus.can_bus_api import NuScenesCanBus

                self._api = NuScenesCanBus(dataroot=str(self.dataroot))
        if self._scene is None or self._scene[0] != scene_name:
            self._scene = (scene_name, CanScene(self._api, scene_name))
        telemetry = self._scene[1].telemetry(ts, heading)
        if telemetry is None:
            return None
        where = self.dataroot / "can_bus" / f"{scene_name}_pose.json (or _steeranglefeedback.json)"
        values = {"vel": telemetry.speed_mps, "rotation_rate": telemetry.yaw_rate_rps}
        source_checks.check_can(dict(values, steering=telemetry.steering_deg), where, sample_token)
        return telemetry


def pose_telemetry(p0: Mapping, p1: Mapping, heading: float) -> Telemetry:
    """Speed and yaw rate by central differences of the LIDAR_TOP ego poses before and after the
    keyframe; steering from the kinematic bicycle model (poses do not observe it)."""
    dt = (p1["timestamp"] - p0["timestamp"]) * 1e-6
    if dt <= 0.0:
        return Telemetry(0.0, 0.0, 0.0, heading, "ego_pose")
    yaw = math.radians(heading)
    dx, dy = (np.array(p1["translation"][:2]) - np.array(p0["translation"][:2])) / dt
    speed = float(dx * math.cos(yaw) + dy * math.sin(yaw))
    dyaw = yaw_of(quat(p1["rotation"])) - yaw_of(quat(p0["rotation"]))
    yaw_rate = math.atan2(math.sin(dyaw), math.cos(dyaw)) / dt
    wheel = math.atan(ZOE_WHEELBASE_M * yaw_rate / speed) if abs(speed) > 0.5 else 0.0
    return Telemetry(speed, yaw_rate, math.degrees(wheel) * ZOE_STEERING_RATIO, heading, "ego_pose")


def keyframe_order(
    scenes: Iterable[tuple[str, str]], sample: Callable[[str], tuple[int, str]]
) -> list[tuple[str, int, str]]:
    """(scene name, k, sample token) of every keyframe: `scenes` (name, first sample token) by name,
    each scene's linked samples (`sample(token)`: its timestamp and next token) by timestamp."""
    out = []
    for name, token in sorted(scenes, key=lambda scene: scene[0]):
        samples = []
        while token:
            timestamp, following = sample(token)
            samples.append((timestamp, token))
            token = following
        samples.sort(key=lambda s: s[0])
        out.extend((name, k, token) for k, (_, token) in enumerate(samples))
    return out


class KeyframeSource:
    """What both readers of a source share (extract.Source, source_index.IndexSource): the keyframe
    index (`_order`, `_index` from `keyframe_order`) and a Frame's assembly, whose hooks read a
    keyframe's records, each raising its checks where the devkit path reads the record or file."""

    def sample_tokens(self) -> list[str]:
        """Every keyframe's sample token in (scene name, timestamp) order."""
        return list(self._order)

    def scenes(self) -> list[str]:
        """Scene names in order."""
        return list(dict.fromkeys(self._index[t][0] for t in self._order))

    def frame_index(self, token: str) -> tuple[str, int]:
        """(scene name, keyframe index within the scene) of a sample token."""
        if token not in self._index:
            raise DatasetError(f"sample token {token!r} is not in {self.dataroot}/{self.version}")
        return self._index[token]

    def scene_split(self, scene_name: str) -> str:
        """ "train" or "val": the dataroot's own splits.json if it has one (synthetic sources), else
        the devkit's official split (mini_train/mini_val for v1.0-mini, train/val for v1.0-trainval)."""
        splits = self._split_table()
        if scene_name not in splits:
            raise DatasetError(
                f"scene {scene_name!r} is in neither the train nor the val split of {self.version}"
            )
        return splits[scene_name]

    def frames(self, tokens: Iterable[str] | None = None) -> Iterator[Frame]:
        """Frames of the given sample tokens (default: all), in (scene name, timestamp) order."""
        if tokens is None:
            ordered = self._order
        else:
            wanted = set(tokens)
            for t in wanted:
                self.frame_index(t)
            ordered = [t for t in self._order if t in wanted]
        for token in ordered:
            yield self.frame(token)

    def frame(self, token: str, sensors: bool = True) -> Frame:
        """The Frame of one sample token. sensors=False reads no sensor file (no LiDAR, radar or
        camera): pose, telemetry and objects only, for the outcome's future keyframes (SPEC 14)."""
        scene_name, _ = self.frame_index(token)
        kf = self._keyframe(token)
        pose = self._pose(kf)
        ego = ego_frame(pose)
        telemetry = self._telemetry(kf, scene_name, ego)
        if sensors:
            lidar, lidar_ring = lidar_points(*self._lidar(kf))
            radar = tuple(d for found in self._radar(kf) for d in radar_detections(*found, ego))
        else:
            lidar, lidar_ring, radar = np.zeros((0, 3), np.float32), None, ()
        return Frame(
            sample_token=token,
            scene=scene_name,
            timestamp_us=self._timestamp(kf),
            telemetry=telemetry,
            lidar=lidar,
            lidar_ring=lidar_ring,
            ego_pose=pose_tuple(pose),
            radar=radar,
            objects=self._objects(kf, ego, telemetry.speed_mps),
            cameras=self._cameras(kf) if sensors else {},
        )
