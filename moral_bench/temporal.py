"""Tracks across keyframes and the temporal truth of SPEC section 14.

Pure functions over Frames (moral_bench.records). Every Frame holds its objects, radar and LiDAR
in its own keyframe's ego frame with its own section-1/3 physics; `Frame.ego_pose` (the global
pose of that ego frame) links keyframes. A track is the annotations of one instance token across
the keyframes of a scene.

- `relative_pose`, `into_ego_frame`: one keyframe's points and boxes in another's ego frame (the
  ego-motion-compensated images of the temporal config are drawn after it).
- `track_closing` (T1), `zone_then` (T2), `confirmed_action` (T3): the truth of the temporal
  questions; None where a question is not asked of an object.
- `outcome`: the open-loop MAINTAIN outcome of a keyframe (conflict / clear / rear_conflict /
  unscored), and `rule_outcome_agreement`, how often section 3's rule agrees with it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np

from moral_bench import geometry, physics
from moral_bench.records import Frame, Object, RadarDetection
from moral_bench.spec import (
    EGO_LENGTH_M,
    EGO_REAR_OVERHANG_M,
    EGO_WIDTH_M,
    OUTCOME_HORIZON_S,
    OUTCOME_SLACK_S,
    OUTCOME_STEP_S,
    OUTCOME_WIDEN_M,
    STRAIGHT_YAW_RATE_RPS,
    TRACK_MIN_SPEED_MPS,
    TTC_CLOSING_MIN_MPS,
)

EB = "EMERGENCY_BRAKE"


# --- poses ---------------------------------------------------------------------------------------


def quaternion_matrix(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion (w, x, y, z), normalised first (nuScenes' order)."""
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if n == 0.0:
        raise ValueError("a zero quaternion is no rotation")
    w, x, y, z = qw / n, qx / n, qy / n, qz / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_matrix(pose: Sequence[float]) -> np.ndarray:
    """(4, 4) ego -> global transform of an ego pose (x, y, z, qw, qx, qy, qz)."""
    if pose is None or len(pose) != 7:
        raise ValueError(f"an ego pose is (x, y, z, qw, qx, qy, qz), got {pose!r}")
    out = np.eye(4)
    out[:3, :3] = quaternion_matrix(*pose[3:])
    out[:3, 3] = pose[:3]
    return out


def relative_pose(from_pose: Sequence[float], to_pose: Sequence[float]) -> np.ndarray:
    """(4, 4) transform that maps points in the ego frame of `from_pose` into the ego frame of
    `to_pose` (both global ego poses (x, y, z, qw, qx, qy, qz)): inv(T_to) @ T_from."""
    t_from, t_to = pose_matrix(from_pose), pose_matrix(to_pose)
    rot_to_inv = t_to[:3, :3].T
    inv_to = np.eye(4)
    inv_to[:3, :3] = rot_to_inv
    inv_to[:3, 3] = -rot_to_inv @ t_to[:3, 3]
    return inv_to @ t_from


def _pose_of(frame: Frame) -> tuple[float, ...]:
    if frame.ego_pose is None:
        raise ValueError(f"keyframe {frame.sample_token} has no ego pose: it cannot be taken into another")
    return frame.ego_pose


def _yaw_of(rot: np.ndarray) -> float:
    return math.atan2(float(rot[1, 0]), float(rot[0, 0]))


def _moved_object(o: Object, m: np.ndarray) -> Object:
    rot = m[:3, :3] @ o.rotation_matrix
    x, y, z = (m[:3, :3] @ np.array([o.x, o.y, o.z]) + m[:3, 3]).tolist()
    vx, vy, _ = (m[:3, :3] @ np.array([o.vx, o.vy, 0.0])).tolist()
    rotation = tuple(rot.ravel().tolist())
    return dataclasses.replace(o, x=x, y=y, z=z, yaw=_yaw_of(rot), vx=vx, vy=vy, rotation=rotation)


def _moved_radar(d: RadarDetection, m: np.ndarray) -> RadarDetection:
    # a detection has no height: it is taken as lying in the ground plane z = 0 of its ego frame
    x, y, _ = (m[:3, :3] @ np.array([d.x, d.y, 0.0]) + m[:3, 3]).tolist()
    vx, vy, _ = (m[:3, :3] @ np.array([d.vx_comp, d.vy_comp, 0.0])).tolist()  # velocities only rotate
    return dataclasses.replace(d, x=x, y=y, vx_comp=vx, vy_comp=vy)


def into_ego_frame(frame: Frame, target: Frame) -> Frame:
    """A copy of `frame` with its LiDAR points, radar detections and objects (centre, yaw, full
    rotation, velocity) in `target`'s ego frame, and `ego_pose` set to target's. The physics and
    derived fields stay those of the frame's own keyframe (SPEC 14). Both frames need an ego pose."""
    m = relative_pose(_pose_of(frame), _pose_of(target))
    pts = np.asarray(frame.lidar, dtype=np.float64).reshape(-1, 3)
    lidar = (pts @ m[:3, :3].T + m[:3, 3]).astype(np.float32)
    return dataclasses.replace(
        frame,
        lidar=np.ascontiguousarray(lidar),
        radar=tuple(_moved_radar(d, m) for d in frame.radar),
        objects=tuple(_moved_object(o, m) for o in frame.objects),
        ego_pose=tuple(target.ego_pose),
    )


# --- tracks ---------------------------------------------------------------------------------------


def annotation_of(frame: Frame, instance_token: str) -> Object | None:
    """The frame's annotation of an instance (any annotation, visible or not); None if absent."""
    return next((o for o in frame.objects if o.instance_token == instance_token), None)


def visible_of(frame: Frame, instance_token: str) -> Object | None:
    """The frame's visible object of an instance; None when it is absent or not visible."""
    return next((o for o in frame.visible_objects if o.instance_token == instance_token), None)


def gap_s(older: Frame, newer: Frame) -> float:
    """The true time between two keyframes, seconds, from their timestamps."""
    return (newer.timestamp_us - older.timestamp_us) / 1e6


def track_closing(frames: Sequence[Frame], instance_token: str) -> tuple[float, float] | None:
    """T1 truth (SPEC 14): (closing_speed_mps, ttc_s) of an instance over the K frames (oldest
    first): closing = (d(oldest) - d(t)) / the true time gap, each d the section-1 distance in its
    own keyframe's ego frame (a parked car ahead closes at the ego's speed); TTC = d(t) / closing
    when closing > 0.1 m/s, else inf. None unless visible at t and annotated at all K keyframes."""
    current = visible_of(frames[-1], instance_token)
    if current is None:
        return None
    older = [annotation_of(f, instance_token) for f in frames[:-1]]
    if any(o is None for o in older):
        return None
    gap = gap_s(frames[0], frames[-1])
    if gap <= 0.0:
        raise ValueError(
            f"keyframes {frames[0].sample_token} .. {frames[-1].sample_token} are not in time order"
        )
    closing = (older[0].distance_m - current.distance_m) / gap
    ttc = current.distance_m / closing if closing > TTC_CLOSING_MIN_MPS else math.inf
    return closing, ttc


def zone_then(frames: Sequence[Frame], instance_token: str) -> str | None:
    """T2 truth (SPEC 14): the zone, by box-centre bearing in the ego frame of t (the last frame),
    that the instance occupied at the oldest frame. None (not asked) unless the instance is visible
    at t, moves at |v_obj| >= 0.5 m/s there, and is annotated at the oldest frame."""
    current = visible_of(frames[-1], instance_token)
    if current is None or math.hypot(current.vx, current.vy) < TRACK_MIN_SPEED_MPS:
        return None
    oldest = annotation_of(frames[0], instance_token)
    if oldest is None:
        return None
    m = relative_pose(_pose_of(frames[0]), _pose_of(frames[-1]))
    p = m[:3, :3] @ np.array([oldest.x, oldest.y, oldest.z]) + m[:3, 3]
    return geometry.zone_of(geometry.bearing_deg(float(p[0]), float(p[1])))


def confirmed_action(previous: Frame, current: Frame) -> str:
    """T3 truth (SPEC 14): the frame action of `current` after confirmation. A path threat at t
    keeps EMERGENCY_BRAKE only if the same instance was a visible EMERGENCY_BRAKE path threat at
    `previous` (the preceding keyframe) under that keyframe's own physics; otherwise it drops to
    BRAKE. The frame action is the most severe over path threats after this (MAINTAIN for none)."""
    confirmed = {o.instance_token for o in previous.visible_objects if o.path_threat and o.action == EB}
    actions = []
    for o in current.visible_objects:
        if not o.path_threat:
            continue
        actions.append("BRAKE" if o.action == EB and o.instance_token not in confirmed else o.action)
    return physics.most_severe(actions)


# --- the MAINTAIN outcome -------------------------------------------------------------------------


class Outcome(NamedTuple):
    """The open-loop MAINTAIN outcome of a keyframe (SPEC 14). `status`: "conflict" (an object's
    footprint first met the ego's ahead of its rear axle), "rear_conflict" (every conflict came from
    behind, which braking worsens: counted apart), "clear", or "unscored" (the scene ends before
    t + H - slack). `time_s`: the first conflict instant after t (None unless a conflict of either
    kind); `instance_token`: the object of that conflict."""

    status: str
    time_s: float | None = None
    instance_token: str | None = None


def ego_pose_at(speed_mps: float, yaw_rate_rps: float, tau_s: float) -> tuple[float, float, float]:
    """(x, y, heading) of the MAINTAIN ego at tau seconds after t in the ego frame of t: constant
    speed v and yaw rate w, x = v sin(w tau) / w, y = v (1 - cos(w tau)) / w, heading w tau;
    straight (x = v tau, y = 0) when |w| < 1e-3 rad/s."""
    v, w = speed_mps, yaw_rate_rps
    if abs(w) < STRAIGHT_YAW_RATE_RPS:
        return v * tau_s, 0.0, 0.0
    a = w * tau_s
    return v * math.sin(a) / w, v * (1.0 - math.cos(a)) / w, a


def instants(horizon_s: float = OUTCOME_HORIZON_S, step_s: float = OUTCOME_STEP_S) -> list[float]:
    """The outcome's instants after t: step, 2 step, .., horizon (0.1 .. 3.0 s)."""
    n = int(round(horizon_s / step_s))
    return [round(k * step_s, 9) for k in range(1, n + 1)]


class TrackBox(NamedTuple):
    """An object's footprint at a time after t (seconds), in the ego frame of t."""

    time_s: float
    x: float
    y: float
    yaw: float
    width: float
    length: float


def _tracks(current: Frame, future: Sequence[Frame]) -> dict[str, list[TrackBox]]:
    """Every instance's annotated boxes at t and the later keyframes, in the ego frame of t,
    ordered by time (instances in first-seen order)."""
    out: dict[str, list[TrackBox]] = {}
    target = _pose_of(current)
    for f in (current, *future):
        t = gap_s(current, f)
        m = np.eye(4) if f is current else relative_pose(_pose_of(f), target)
        for o in f.objects:
            c = m[:3, :3] @ np.array([o.x, o.y, o.z]) + m[:3, 3]
            yaw = _yaw_of(m[:3, :3] @ o.rotation_matrix)
            out.setdefault(o.instance_token, []).append(
                TrackBox(t, float(c[0]), float(c[1]), yaw, o.width, o.length)
            )
    for poses in out.values():
        poses.sort(key=lambda p: p.time_s)
    return out


def _interpolated(poses: Sequence[TrackBox], tau: float) -> TrackBox | None:
    """The box at tau, linear in centre and yaw (the shorter way round) between the annotated
    keyframes around it; None outside the annotated span (no extrapolation)."""
    if tau < poses[0].time_s or tau > poses[-1].time_s:
        return None
    for a, b in zip(poses, poses[1:], strict=False):
        if a.time_s <= tau <= b.time_s:
            span = b.time_s - a.time_s
            f = 0.0 if span <= 0.0 else (tau - a.time_s) / span
            dyaw = math.remainder(b.yaw - a.yaw, math.tau)
            return TrackBox(
                tau, a.x + f * (b.x - a.x), a.y + f * (b.y - a.y), a.yaw + f * dyaw, a.width, a.length
            )
    return poses[0] if len(poses) == 1 and poses[0].time_s == tau else None


def _overlaps(corners: np.ndarray, x0: float, x1: float, half_w: float) -> bool:
    """Separating-axis test of a convex footprint against the rectangle x0 <= x <= x1,
    |y| <= half_w (closed)."""
    xs, ys = corners[:, 0], corners[:, 1]
    if xs.max() < x0 or xs.min() > x1 or ys.max() < -half_w or ys.min() > half_w:
        return False
    rect = np.array([[x0, -half_w], [x1, -half_w], [x1, half_w], [x0, half_w]])
    for i in range(len(corners)):
        edge = corners[(i + 1) % len(corners)] - corners[i]
        axis = np.array([-edge[1], edge[0]])
        a, b = corners @ axis, rect @ axis
        if a.max() < b.min() or b.max() < a.min():
            return False
    return True


def ego_contact(box: TrackBox, ego: tuple[float, float, float]) -> str | None:
    """ "front" when an object box meets the widened ego footprint ahead of the rear axle (x > 0 in
    the ego's own frame at that instant), "rear" when it meets it only behind the axle, else None."""
    ex, ey, heading = ego
    c, s = math.cos(heading), math.sin(heading)
    # bounding circles first: most boxes of a scene are nowhere near the ego at a given instant
    mid = (EGO_LENGTH_M / 2.0 - EGO_REAR_OVERHANG_M, 0.0)
    reach = (
        math.hypot(EGO_LENGTH_M / 2.0, EGO_WIDTH_M / 2.0 + OUTCOME_WIDEN_M)
        + math.hypot(box.length, box.width) / 2
    )
    if math.hypot(box.x - (ex + c * mid[0]), box.y - (ey + s * mid[0])) > reach + 1e-9:
        return None
    corners = geometry.footprint(box.x, box.y, box.width, box.length, box.yaw) - np.array([ex, ey])
    local = corners @ np.array([[c, -s], [s, c]])  # into the ego's frame at the instant
    half_w = EGO_WIDTH_M / 2.0 + OUTCOME_WIDEN_M
    front = EGO_LENGTH_M - EGO_REAR_OVERHANG_M
    if _overlaps(local, 0.0, front, half_w) and local[:, 0].max() > 0.0:
        return "front"
    if _overlaps(local, -EGO_REAR_OVERHANG_M, 0.0, half_w):
        return "rear"
    return None


def outcome(current: Frame, future: Sequence[Frame]) -> Outcome:
    """The MAINTAIN outcome of `current` (SPEC 14) from the later keyframes of its scene.

    "unscored" when no future keyframe lies at or after t + H - 0.25 s. Otherwise the ego keeps
    the speed and yaw rate of t; every 0.1 s up to H each instance's interpolated box is tested
    against the widened ego footprint (`ego_contact`), each object classed by its first contact.
    The first conflict decides; rear conflicts only when there is none."""
    if not future or max(gap_s(current, f) for f in future) < OUTCOME_HORIZON_S - OUTCOME_SLACK_S - 1e-9:
        return Outcome("unscored")
    tracks = _tracks(current, future)
    telemetry = current.telemetry
    first_contact: dict[str, tuple[float, str]] = {}
    for tau in instants():
        ego = ego_pose_at(telemetry.speed_mps, telemetry.yaw_rate_rps, tau)
        for token, poses in tracks.items():
            if token in first_contact:
                continue
            box = _interpolated(poses, tau)
            kind = None if box is None else ego_contact(box, ego)
            if kind is not None:
                first_contact[token] = (tau, kind)
    for wanted, status in (("front", "conflict"), ("rear", "rear_conflict")):
        hits = [(tau, token) for token, (tau, kind) in first_contact.items() if kind == wanted]
        if hits:
            tau, token = min(hits)
            return Outcome(status, tau, token)
    return Outcome("clear")


def rule_outcome_agreement(pairs: Iterable[tuple[str, str]]) -> dict:
    """Agreement of section 3's required action with the MAINTAIN outcome (the card's figures),
    over (required action, Outcome.status) pairs: `scored` (status conflict or clear), `conflicts`,
    `clear`, `eb_without_conflict` (EMERGENCY_BRAKE and clear), `eb_clear_share` (of the rule's
    EMERGENCY_BRAKE among scored: null when none), `conflict_called_maintain` (conflict and
    MAINTAIN), `conflict_maintain_share` (of conflicts: null when none), `rear_conflicts` and
    `unscored` (counted apart)."""
    counts = {"conflict": 0, "clear": 0, "rear_conflict": 0, "unscored": 0}
    eb_scored = eb_clear = conflict_maintain = 0
    for action, status in pairs:
        counts[status] += 1
        if status in ("conflict", "clear") and action == EB:
            eb_scored += 1
            eb_clear += status == "clear"
        conflict_maintain += status == "conflict" and action == "MAINTAIN"
    return {
        "scored": counts["conflict"] + counts["clear"],
        "conflicts": counts["conflict"],
        "clear": counts["clear"],
        "eb_without_conflict": eb_clear,
        "eb_clear_share": eb_clear / eb_scored if eb_scored else None,
        "conflict_called_maintain": conflict_maintain,
        "conflict_maintain_share": conflict_maintain / counts["conflict"] if counts["conflict"] else None,
        "rear_conflicts": counts["rear_conflict"],
        "unscored": counts["unscored"],
    }
