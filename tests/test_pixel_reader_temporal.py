"""The pixel reader on stage2-temporal records (baselines/pixel_sequence.py): T1 closing and TTC,
T2 the zone then, T3 the confirmed action, all from cluster displacement between the K images.

A hand-built scene, the ego driving straight at 5 m/s (yaw rate 0), its points written in the ego
frame of t at each image time: a lead car whose rear face is at x = 10, 11, 12 m (driving at 2 m/s),
a pedestrian crossing from (8, -4) to (8, -2.5) and a car parked at x = 15 m, y = -7 m (zone FR).
The expected values are worked out from renderer v1's pixel grid by hand (`_row_centre`): a point at
x lands in row v = floor(448 - 8.96 x), whose centre lies at x = (448 - v - 0.5) / 8.96; the faces'
points sit at y = +-0.05 + 0.1 k, so their nearest pixel centre is 0.5 / 8.96 m off the axis. The
same images come out of the builder's own `sequence_images` from the keyframes in their own ego
frames (ego-motion compensation), so the reader is tested on what the build writes.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest

from moral_bench import grammar, render, temporal
from moral_bench.baselines import pixel_reader as pr
from moral_bench.baselines import pixel_reading as reading
from moral_bench.baselines import pixel_sequence as ps
from moral_bench.records import Frame, Object, Telemetry
from moral_bench.spec import TEMPORAL_CONFIG

SPEED = 5.0
OFFSETS = (-1.0, -0.5, 0.0)
TELEMETRY = Telemetry(SPEED, 0.0, 0.0, 0.0, "can_bus").text()
SCALE = 8.96  # renderer v1: pixels per metre
HALF_PX = 0.5 / SCALE  # the nearest pixel centre of a face straddling y = 0


def _face(x: float, y0: float, y1: float) -> list[tuple[float, float, float]]:
    """Points of a box face seen end-on: x fixed, y from y0 + 0.05 to y1 - 0.05 every 0.1 m."""
    n = round((y1 - y0) / 0.1)
    return [(x, round(y0 + 0.05 + 0.1 * i, 2), 0.8) for i in range(n)]


def _blob(cx: float, cy: float) -> list[tuple[float, float, float]]:
    return [(cx + dx, cy + dy, 1.0) for dx in (-0.3, 0.0, 0.3) for dy in (-0.3, 0.0, 0.3)]


def lead_x(tau: float) -> float:
    return 12.0 + 2.0 * tau


def pedestrian_y(tau: float) -> float:
    return -2.5 + 1.5 * tau


def scene_points(tau: float, extra=()) -> np.ndarray:
    """The scene's points at image time tau, in the ego frame of t."""
    points = _face(lead_x(tau), -0.9, 0.9) + _blob(8.0, pedestrian_y(tau)) + _face(15.0, -7.9, -6.1)
    return np.array(points + [p for part in extra for p in part(tau)], dtype=np.float32)


def _frame(lidar: np.ndarray, tau: float, pose=None) -> Frame:
    return Frame(sample_token=f"{int(10 * -tau):032d}", scene="scene-0001", timestamp_us=int(1e6 * (10 + tau)),
                 telemetry=Telemetry(SPEED, 0.0, 0.0, 0.0, "can_bus"), lidar=lidar, radar=(), objects=(),
                 ego_pose=pose)  # fmt: skip


def sequence_pngs(extra=()) -> list[bytes]:
    """The K images of the scene, drawn by hand: each image's points already in the ego frame of t."""
    return _pngs(tuple(extra))


@functools.cache
def _pngs(extra: tuple) -> list[bytes]:
    return [render.render_png(_frame(scene_points(tau, extra), tau)) for tau in OFFSETS]


def _row_centre(x: float) -> float:
    """The ego x of the pixel-row centre a point at x is drawn in."""
    return (448 - math.floor(448 - x * SCALE) - 0.5) / SCALE


def _answer(question: str, pngs=None, offsets=OFFSETS) -> str:
    prompt = f"Images 1 to 3 at t - 1.0 s, t - 0.5 s and t.\nEgo telemetry at t: {TELEMETRY}.\n\n{question}"
    output = ps.answer_temporal(prompt, TELEMETRY, pngs or sequence_pngs(), list(offsets))
    return output.split("<answer>\n", 1)[1].split("\n</answer>", 1)[0]


T1 = "How fast is {} closing on the ego vehicle? `CLOSING_SPEED: x m/s` and `TTC: y s`."
T2 = "In which zone was {} in the first image (t - 1.0 s)? One line `ZONE_THEN: Z`."
T3 = "What should the ego do now? One line `ACTION: MAINTAIN|MONITOR|BRAKE|EMERGENCY_BRAKE`."


def test_t1_closing_speed_and_ttc_of_the_lead_car_from_its_two_positions_one_second_apart():
    """d(t) from the ego now, d(t - 1.0 s) from where the ego was 1.0 s ago, (-5, 0) in the ego frame
    of t: the rear face's pixel rows hold x = 11.998 and 9.989 m."""
    d_now = math.hypot(_row_centre(12.0), HALF_PX)
    d_then = math.hypot(_row_centre(10.0) + SPEED * 1.0, HALF_PX)
    closing = (d_then - d_now) / 1.0
    assert closing == pytest.approx(2.991, abs=1e-3)  # the truth: 2 m/s of its own, 5 of the ego's
    answer = _answer(T1.format("the vehicle in zone F (front), 10-20m ring"))
    assert answer == grammar.approach(closing, d_now / closing) == "CLOSING_SPEED: 3.0 m/s\nTTC: 4.0 s"


def test_t1_of_a_parked_car_closes_at_about_the_egos_speed():
    """The parked car's face ends at y = -6.1 m (its last point at -6.15 m, pixel centre -6.194 m): it
    closes by the ego's own travel, seen from 15.011 m ahead now and from 5 m further back 1.0 s ago."""
    y = (448 - math.floor(448 + 6.15 * SCALE) - 0.5) / SCALE
    d_now = math.hypot(_row_centre(15.0), y)
    d_then = math.hypot(_row_centre(15.0) + SPEED, y)
    closing = d_then - d_now
    assert closing == pytest.approx(4.709, abs=1e-3)
    answer = _answer(T1.format("the vehicle in zone FR (front-right), 10-20m ring"))
    assert answer == grammar.approach(closing, d_now / closing) == "CLOSING_SPEED: 4.7 m/s\nTTC: 3.4 s"


def test_t2_the_zone_the_pedestrian_held_at_the_oldest_image():
    """Now at (8, -2.5) (bearing -17.4 deg: F); 1.0 s ago at (8, -4) (bearing -26.6 deg: FR)."""
    assert _answer(T2.format("the pedestrian in zone F (front), 5-10m ring")) == "ZONE_THEN: FR"
    # the parked car did not move: the zone then is its zone now
    assert _answer(T2.format("the vehicle in zone FR (front-right), 10-20m ring")) == "ZONE_THEN: FR"


def test_t2_follows_constant_velocity_past_a_nearer_cluster():
    """A second person stands, in the oldest image only, at (8, -2.55): 0.70 m from where the
    pedestrian is at t - 0.5 s (8, -3.25), nearer than the pedestrian's own oldest position, 0.75 m
    away (bearing -17.7 deg: F), and 0.85 m clear of it (two clusters). Going on at the velocity of
    the first step back (-1.5 m/s in y) expects (8, -4) (FR): that cluster is taken."""
    other = lambda tau: _blob(8.0, -2.55) if tau == -1.0 else []  # noqa: E731
    pngs = sequence_pngs([other])
    assert _answer(T2.format("the pedestrian in zone F (front), 5-10m ring"), pngs) == "ZONE_THEN: FR"


def _parked_ahead(x: float):
    return lambda tau: _face(x, -0.9, 0.9)


def test_t3_emergency_brake_confirmed_at_both_times_or_dropped_to_brake():
    """A car parked in the corridor with its face at 4.5 m: TTC 4.5 / 5 = 0.9 s now, and at the image
    before, seen from the ego 2.5 m back, 7.0 / 5 = 1.4 s (EMERGENCY_BRAKE at both: confirmed). At 6.0 m:
    1.2 s now but 8.5 / 5 = 1.7 s before: a new emergency drops to BRAKE. Without it: the lead car,
    TTC 12.0 / 5 = 2.4 s as one static frame reads it: BRAKE."""
    assert _answer(T3, sequence_pngs([_parked_ahead(4.5)])) == "ACTION: EMERGENCY_BRAKE"
    assert _answer(T3, sequence_pngs([_parked_ahead(6.0)])) == "ACTION: BRAKE"
    assert _answer(T3) == "ACTION: BRAKE"


def test_an_object_not_found_in_the_oldest_image_falls_back_to_the_present():
    """A car that appears only at t cannot be tracked: T1 answers what the single-frame reader reads
    of t (no wedge: static, closing at the ego's speed along its bearing), T2 its zone now."""
    late = lambda tau: _face(20.0, 3.1, 4.9) if tau == 0.0 else []  # noqa: E731
    pngs = sequence_pngs([late])
    seen = [o for o in reading.read_objects(reading.decode_png(pngs[-1]), SPEED) if o.band == "20-30m"]
    assert [(o.zone, o.cls) for o in seen] == [("F", "vehicle")]
    threat = seen[0].threat(SPEED)
    bearing = math.atan2(seen[0].y, seen[0].x)
    assert threat.closing_speed_mps == pytest.approx(SPEED * math.cos(bearing))  # 4.9 m/s at 11 deg
    t1 = _answer(T1.format("the vehicle in zone F (front), 20-30m ring"), pngs)
    assert (
        t1 == grammar.approach(threat.closing_speed_mps, threat.ttc_s) == "CLOSING_SPEED: 4.9 m/s\nTTC: 4.1 s"
    )
    assert _answer(T2.format("the vehicle in zone F (front), 20-30m ring"), pngs) == "ZONE_THEN: F"


def test_ego_position_backwards_on_a_straight_line_and_on_an_arc():
    assert ps.ego_position(-1.0, 5.0, 0.0) == (-5.0, 0.0)
    x, y = ps.ego_position(-1.0, 5.0, 0.2)  # radius 25 m, 0.2 rad back along the arc
    assert (x, y) == pytest.approx((25 * math.sin(-0.2), 25 * (1 - math.cos(-0.2))))


# --- on the images the build writes -------------------------------------------------------------


def _own_frames() -> list[Frame]:
    """The scene's keyframes as the source holds them: each in its own ego frame (the ego at global
    x = 5 tau, heading 0), the lead car and the pedestrian annotated, so the truth can be computed."""
    frames = []
    for tau in OFFSETS:
        ego_x = SPEED * tau
        points = scene_points(tau) - np.array([ego_x, 0.0, 0.0], dtype=np.float32)
        objects = (
            _object("lead", lead_x(tau) + 2.3 - ego_x, 0.0, 2.0, 0.0, "vehicle.car", 4.6, 1.8),
            _object("walker", 8.0 - ego_x, pedestrian_y(tau), 0.0, 1.5, "human.pedestrian.adult", 0.6, 0.6),
        )
        frame = _frame(points, tau, (ego_x, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
        frames.append(dataclasses.replace(frame, objects=objects))
    return frames


def _object(name, x, y, vx, vy, category, length, width) -> Object:
    return Object.create(
        ego_speed=SPEED, token=f"ann-{name}-{x:.2f}", instance_token=name, category=category, x=x, y=y,
        z=0.8, width=width, length=length, height=1.6, yaw=0.0, vx=vx, vy=vy, num_lidar_pts=18,
        num_radar_pts=0, visibility=4,
    )  # fmt: skip


@pytest.fixture(scope="module")
def built_pngs() -> list[bytes]:
    from moral_bench.builders.temporal_records import sequence_images

    return sequence_images(_own_frames())


def test_the_builds_ego_compensated_images_are_the_hand_drawn_ones(built_pngs):
    """Each older keyframe's points, taken from its own ego frame into that of t, land on the pixels
    drawn by hand in the ego frame of t: the ego moved 5 m and the parked car did not move at all."""
    assert built_pngs == sequence_pngs()


def test_on_the_builds_images_the_reader_is_within_twenty_percent_of_the_truth(built_pngs):
    frames = _own_frames()
    closing, ttc = temporal.track_closing(frames, "lead")
    assert closing == pytest.approx(3.0) and ttc == pytest.approx(12.0 / 3.0)
    answer = _answer(T1.format("the vehicle in zone F (front), 10-20m ring"), built_pngs)
    read_closing, read_ttc = (float(line.split()[1]) for line in answer.splitlines())
    assert abs(read_closing - closing) <= 0.2 * closing and abs(read_ttc - ttc) <= 0.2 * ttc
    assert temporal.zone_then(frames, "walker") == "FR"
    assert _answer(T2.format("the pedestrian in zone F (front), 5-10m ring"), built_pngs) == "ZONE_THEN: FR"


def test_predictions_over_temporal_rows_read_only_the_student_columns():
    rows = [
        {"id": "s2t-a-track_closing-0", "telemetry": TELEMETRY, "image_offsets_s": list(OFFSETS),
         "prompt": f"Ego telemetry at t: {TELEMETRY}.\n" + T1.format("the vehicle in zone F (front), 10-20m ring"),
         "bev_sequence": [{"bytes": png, "path": None} for png in sequence_pngs()]},
    ]  # fmt: skip
    (line,) = pr.predictions(rows, TEMPORAL_CONFIG)
    assert line["id"] == "s2t-a-track_closing-0"
    assert line["meta"] == {"condition": "pixel-reader", "reader_version": pr.READER_VERSION}
    assert "<answer>\nCLOSING_SPEED: 3.0 m/s\nTTC: 4.0 s\n</answer>" in line["output"]
    assert pr.stage_of("stage2-temporal-no_lidar") == TEMPORAL_CONFIG


def test_a_variant_without_images_is_read_as_k_blank_images():
    """text_only rows hold a null sequence: nothing is seen, so nothing closes and the zone is the
    reader's default, F, for every question (as the single-frame reader on a blank BEV)."""
    rows = [
        {"id": f"s2t-a-{q}-0", "telemetry": TELEMETRY, "image_offsets_s": list(OFFSETS), "bev_sequence": None,
         "prompt": f"Ego telemetry at t: {TELEMETRY}.\n" + question.format("the vehicle in zone F (front), 10-20m ring")}
        for q, question in (("track_closing", T1), ("zone_history", T2), ("decision_confirmed", T3))
    ]  # fmt: skip
    answers = [
        line["output"].split("<answer>\n")[1].split("\n</answer>")[0]
        for line in pr.predictions(rows, "stage2-temporal-text_only")
    ]
    assert answers == ["CLOSING_SPEED: 0.0 m/s\nTTC: inf", "ZONE_THEN: F", "ACTION: MAINTAIN"]
