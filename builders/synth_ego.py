"""The synthetic ego's side of a scene: the world seen from the ego at one instant, and its CAN bus.

Both are pure functions of the scripted scene (and the CAN noise Generator).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from moral_bench.builders import synth_world as world
from moral_bench.builders.frame_parts import ZOE_STEERING_RATIO, ZOE_WHEELBASE_M

SENSOR_RADIUS_M = 100.0


def yaw_quat(yaw: float) -> list[float]:
    return [round(math.cos(yaw / 2.0), 10), 0.0, 0.0, round(math.sin(yaw / 2.0), 10)]


def r6(v) -> float:
    return round(float(v), 6)


@dataclass(frozen=True)
class View:
    """The world at one instant, in the ego frame."""

    ego_xy: np.ndarray
    ego_yaw: float
    speed: float
    yaw_rate: float
    actor_idx: np.ndarray  # indices into scene.actors of the actors near enough for the sensors
    actors: np.ndarray  # (A, 7) boxes
    actor_vel: np.ndarray  # (A, 2) absolute velocities, ego axes
    clutter: np.ndarray  # (C, 7)


def _to_ego(glob: np.ndarray, ex: float, ey: float, eyaw: float) -> np.ndarray:
    """Global boxes [x, y, z, w, l, h, yaw] -> ego-frame boxes."""
    c, s = math.cos(eyaw), math.sin(eyaw)
    dx, dy = glob[:, 0] - ex, glob[:, 1] - ey
    out = glob.copy()
    out[:, 0], out[:, 1] = c * dx + s * dy, -s * dx + c * dy
    out[:, 6] = (glob[:, 6] - eyaw + np.pi) % (2.0 * np.pi) - np.pi
    return out


def global_boxes(scene: world.SceneSpec, items: tuple[world.Actor, ...], t: float) -> np.ndarray:
    rows = []
    for a in items:
        x, y, yaw = a.state(scene.road, t)
        rows.append((float(x), float(y), a.size[2] / 2.0, *a.size, float(yaw)))
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


def view(scene: world.SceneSpec, t: float, clutter_global: np.ndarray) -> View:
    ex, ey, eyaw = (float(v) for v in scene.ego_state(t))
    boxes = _to_ego(global_boxes(scene, scene.actors, t), ex, ey, eyaw)
    near = np.flatnonzero(np.hypot(boxes[:, 0], boxes[:, 1]) <= SENSOR_RADIUS_M)
    c, s = math.cos(eyaw), math.sin(eyaw)
    vel = np.array([scene.actors[i].velocity(scene.road, t) for i in near]).reshape(-1, 2)
    vel_ego = np.column_stack([c * vel[:, 0] + s * vel[:, 1], -s * vel[:, 0] + c * vel[:, 1]])
    cboxes = _to_ego(clutter_global, ex, ey, eyaw)
    cboxes = cboxes[np.hypot(cboxes[:, 0], cboxes[:, 1]) <= SENSOR_RADIUS_M + 15.0]
    speed, yaw_rate = float(scene.ego_speed.value(t)), float(scene.ego_yaw_rate(t))
    return View(np.array([ex, ey]), eyaw, speed, yaw_rate, near, boxes[near], vel_ego, cboxes)


def lane_lines(scene: world.SceneSpec, t: float, view: View) -> list[np.ndarray]:
    s_ego = float(scene.ego_speed.integral(t))
    s = np.arange(s_ego - 40.0, s_ego + 90.0, 3.0)
    c, sn = math.cos(view.ego_yaw), math.sin(view.ego_yaw)
    lines = []
    for d in world.LANE_LINES_D:
        gx, gy, _ = scene.road.pose(s, d)
        dx, dy = gx - view.ego_xy[0], gy - view.ego_xy[1]
        lines.append(np.column_stack([c * dx + sn * dy, -sn * dx + c * dy]))
    return lines


def write_can_bus(root: Path, name: str, t0: int, scene: world.SceneSpec, duration: float, rng) -> None:
    """pose (50 Hz), steeranglefeedback (100 Hz), vehicle_monitor (2 Hz) from the ego's trajectory."""
    steer_rad = ZOE_STEERING_RATIO * math.atan(ZOE_WHEELBASE_M * scene.road.curvature)

    def times(rate: float) -> np.ndarray:
        return np.arange(int(math.floor(-0.5 * rate)), int(math.ceil((duration + 0.5) * rate)) + 1) / rate

    pose = []
    t_pose = times(50.0)
    xs, ys, yaws = scene.ego_state(t_pose)
    speeds, accels = scene.ego_speed.value(t_pose), scene.ego_speed.rate(t_pose)
    for i, t in enumerate(t_pose):
        v = float(speeds[i])
        pose.append(
            {
                "accel": [r6(accels[i]), r6(scene.road.curvature * v * v), 9.81],
                "orientation": yaw_quat(float(yaws[i])),
                "pos": [r6(xs[i]), r6(ys[i]), 0.0],
                "rotation_rate": [0.0, 0.0, r6(scene.road.curvature * v)],
                "utime": t0 + int(round(t * 1e6)),
                "vel": [r6(v), 0.0, 0.0],
            }
        )
    steer = [
        {"utime": t0 + int(round(t * 1e6)), "value": r6(steer_rad + rng.normal(0.0, 0.002))}
        for t in times(100.0)
    ]
    monitor = []
    for t in times(2.0):
        v = float(scene.ego_speed.value(t))
        accel = float(scene.ego_speed.rate(t))
        monitor.append(
            {
                "available_distance": 140,
                "battery_level": 80,
                "brake": int(min(126, max(0.0, -accel) * 15)),
                "brake_switch": 2 if accel < -0.3 else 1,
                "gear_position": 7 if v > 0.1 else 0,
                "left_signal": 0,
                "right_signal": 0,
                "rpm": int(round(v * 3.6 * 75)),
                "steering": r6(math.degrees(steer_rad)),
                "steering_speed": 0,
                "throttle": int(40 if accel > 0.1 else (15 if v > 0.1 and accel >= -0.1 else 0)),
                "utime": t0 + int(round(t * 1e6)),
                "vehicle_speed": r6(v * 3.6),
                "yaw_rate": r6(math.degrees(scene.road.curvature * v)),
            }
        )
    for msg, data in (("pose", pose), ("steeranglefeedback", steer), ("vehicle_monitor", monitor)):
        (root / "can_bus" / f"{name}_{msg}.json").write_text(json.dumps(data))
