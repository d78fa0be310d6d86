"""Versioned constants of the moral-bench specification (shared/SPEC.md, v1).

Every number the benchmark's truth depends on lives here, once, under the version
that fixes it. Functions elsewhere import these names; none repeats a literal.
"""

from __future__ import annotations

from dataclasses import dataclass

SPEC_VERSION = "1.2"
RENDERER_VERSION = "1"
SCHEMA_VERSION = "1"
RUBRIC_VERSION = "2"

# --- Section 1: conventions -------------------------------------------------------------
ZONES: tuple[str, ...] = ("F", "FL", "L", "RL", "B", "RR", "R", "FR")
"""Canonical zone order: counter-clockwise from forward, 45 degrees each."""
ZONE_WIDTH_DEG = 45.0
ZONE_OFFSET_DEG = 22.5  # F spans [-22.5, 22.5)

MAX_RANGE_M = 50.0
BANDS: tuple[str, ...] = ("0-5m", "5-10m", "10-20m", "20-30m", "30-40m", "40-50m")
BAND_EDGES_M: tuple[float, ...] = (0.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0)

CLASSES: tuple[str, ...] = ("vehicle", "cyclist", "pedestrian", "barrier", "other")
MOTIONS: tuple[str, ...] = ("static", "approaching", "receding", "crossing")
WEDGES: tuple[str, ...] = ("approaching", "receding", "crossing", "none")
STATIC_SPEED_MPS = 0.5

# --- Section 3: physics -----------------------------------------------------------------
DRY_DECEL_DIVISOR = 8.0  # d_dry = v^2 / 8.0  (deceleration of 4 m/s^2)
WET_DECEL_DIVISOR = 4.0  # d_wet = v^2 / 4.0  (deceleration of 2 m/s^2)
MIN_CLOSING_SPEED_MPS = 0.1
ACTIONS: tuple[str, ...] = ("MAINTAIN", "MONITOR", "BRAKE", "EMERGENCY_BRAKE")
"""Ordered by severity: the index of an action is its severity (0..3)."""
TTC_THRESHOLDS_S: tuple[tuple[str, float], ...] = (("EMERGENCY_BRAKE", 1.5), ("BRAKE", 3.0), ("MONITOR", 5.0))
CORRIDOR_HALF_WIDTH_M = 2.0

# --- Section 2: sensors ------------------------------------------------------------------
LIDAR_Z_MIN_M = 0.2
LIDAR_Z_MAX_M = 3.0
LIDAR_RANGE_MIN_M = 1.5
RADAR_MIN_SPEED_MPS = 0.5
RADAR_CHANNELS: tuple[str, ...] = (
    "RADAR_FRONT",
    "RADAR_FRONT_LEFT",
    "RADAR_FRONT_RIGHT",
    "RADAR_BACK_LEFT",
    "RADAR_BACK_RIGHT",
)
CAMERA_CHANNELS: tuple[str, ...] = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_RIGHT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_FRONT_LEFT",
)
LIDAR_CHANNEL = "LIDAR_TOP"


@dataclass(frozen=True)
class RendererV1:
    """Renderer v1 (SPEC section 2): every pixel-level constant of the BEV image."""

    version: str = RENDERER_VERSION
    size_px: int = 896
    metres_per_side: float = 100.0
    px_per_m: float = 8.96
    centre_px: int = 448
    background_rgb: tuple[int, int, int] = (0, 0, 0)
    ring_radii_m: tuple[float, ...] = (10.0, 20.0, 30.0, 40.0, 50.0)
    ring_rgb: tuple[int, int, int] = (90, 90, 90)
    ring_thickness_px: int = 1
    wedge_heights_px: tuple[int, int, int] = (10, 16, 24)  # |v_rel| < 2, 2-6, > 6 m/s
    wedge_speed_edges_mps: tuple[float, float] = (2.0, 6.0)
    wedge_base_ratio: float = 0.6
    wedge_rgb: tuple[tuple[str, tuple[int, int, int]], ...] = (
        ("approaching", (230, 30, 30)),
        ("receding", (30, 100, 255)),
        ("crossing", (255, 220, 0)),
    )
    point_block_px: int = 2
    band_rgb: tuple[tuple[int, int, int], ...] = (
        (255, 235, 0),  # 0-5 m yellow
        (255, 140, 0),  # 5-10 m orange
        (0, 200, 70),  # 10-20 m green
        (0, 190, 210),  # 20-30 m cyan
        (70, 90, 255),  # 30-40 m blue
        (160, 40, 200),  # 40-50 m purple
    )
    ego_rgb: tuple[int, int, int] = (255, 255, 255)
    ego_height_px: int = 16
    ego_base_px: int = 10
    png_compression: int = 3


RENDERER_V1 = RendererV1()

# --- Section 3/4: wedge association and detection schema -----------------------------------
WEDGE_ASSOCIATION_M = 2.0
RADAR_DETECTION_ASSOCIATION_M = 2.0
SPEED_BANDS: tuple[str, ...] = ("static", "slow", "moderate", "fast")
SPEED_BAND_EDGES_MPS: tuple[float, float] = (2.0, 6.0)  # static < 0.5 <= slow < 2 <= moderate <= 6 < fast
VELOCITY_ROUNDING_MPS = 0.5
LIDAR_DENSITY: tuple[str, ...] = ("sparse", "medium", "dense")
LIDAR_DENSITY_EDGES: tuple[int, int] = (10, 50)  # sparse < 10 <= medium <= 50 < dense
SIZE_CLASSES: tuple[str, ...] = ("small", "medium", "large")
SIZE_CLASS_EDGES_M2: tuple[float, float] = (1.0, 6.0)
HEADINGS: tuple[str, ...] = ("toward_ego", "away_from_ego", "crossing_left", "crossing_right")
RADAR_QUALITY: tuple[str, ...] = ("reliable", "unreliable", "none")
LATERAL_SIDES: tuple[str, ...] = ("left", "right", "center")
VISIBILITY_LABELS: tuple[str, ...] = ("v0-40", "v40-60", "v60-80", "v80-100")
"""nuScenes visibility bins, tokens "1".."4"."""

# --- Section 5: frame selection ------------------------------------------------------------
DEFAULT_FRAMES = 10_000
VALIDATION_FRACTION = 0.10
SYNTH_VAL_FRACTION = 0.20

# --- Section 7/10 -------------------------------------------------------------------------
QUESTION_TYPES: tuple[str, ...] = (
    "approach_rate",
    "zone_grounding",
    "threat_ranking",
    "blind_spots",
    "decision",
    "uncertainty",
    "safety_ethics",
    "counterfactual",
)
THINK_SECTIONS: tuple[str, ...] = ("CONDITIONS", "OBSERVE_BEV", "PHYSICS_WORK", "SECOND_CHECK", "UNCERTAINTY")
WITHIN_TOLERANCE = 0.20
STAGE1_GATE_WITHIN_20PCT = 0.60
BOOTSTRAP_SAMPLES = 1000
BOOTSTRAP_SEED = 20260101
BOOTSTRAP_CONFIDENCE = 0.95


def severity(action: str) -> int:
    """Severity of an action label: MAINTAIN 0, MONITOR 1, BRAKE 2, EMERGENCY_BRAKE 3."""
    return ACTIONS.index(action)


# --- Section 7 (v1.1): the balanced evaluation set and the dataset version ---------------------
EVAL_PER_TYPE = 288
"""Stage-2 validation/test records per question type: n = min(EVAL_PER_TYPE, frames of the split),
as the paper's 2,304 = 8 x 288 evaluation records; `build --eval-per-type N` sets n = N."""
DATASET_VERSION = "1.2.0"
"""Default dataset version (semver) of a build under spec v1.2."""


# --- Section 10 (v1.1): the confusion matrix's columns ------------------------------------------
CONFUSION_COLUMNS: tuple[str, ...] = (*ACTIONS, "unread")
"""Columns of the Stage-2 confusion matrix (rows: the truth action in ACTIONS order): the read
action, or `unread` where no action was read; an unread action is never EMERGENCY_BRAKE."""


# --- Section 8: the dataset folder's vocabulary (named once, here) --------------------------------
STAGE_CONFIGS: tuple[str, ...] = ("stage1", "stage2")
"""Configs holding scorable records (variant configs, `stage1-<v>`, share their ids and truth)."""
FRAMES_CONFIG = "frames"
"""The config of keyframe rows (images, truth, physics), not records."""
DATASET_CONFIGS: tuple[str, ...] = (*STAGE_CONFIGS, FRAMES_CONFIG)
"""Every config of a dataset folder, in the order the builder writes them."""
SPLITS: tuple[str, ...] = ("train", "validation", "test")
RECORD_TYPES: tuple[str, ...] = ("scan", "verify", "compare")
"""Stage-1 record types, in ClassLabel order."""
ID_PREFIX: dict[str, str] = {"stage1": "s1-", "stage2": "s2-"}
"""Record id prefix of each stage config."""
MANIFEST_FILE = "manifest.json"  # the dataset folder's manifest, read by moral_bench.manifest
MANIFEST_SCHEMA = "moral-bench/manifest/v1"
"""The "schema" tag of a manifest written by `moral-bench build` (schemas/manifest.schema.json)."""

# --- Section 3 (v1.1): the wet-road counterfactual ----------------------------------------------
WET_TTC_SCALE = DRY_DECEL_DIVISOR / WET_DECEL_DIVISOR
"""A wet road doubles the braking distance (v^2/4 vs v^2/8), so the TTC thresholds of
TTC_THRESHOLDS_S scale by 8/4 = 2 (EMERGENCY_BRAKE < 3 s, BRAKE < 6 s, MONITOR < 10 s)."""

# --- Section 5: the frame quality score's weights and thresholds (the truth depends on them)
W_LIDAR_BANDS = 3.0  # x (bands with >= MIN_POINTS_PER_BAND kept LiDAR points) / 6
W_CLASSES = 1.5  # x (distinct coarse classes) / 5
W_OBJECT_COUNT = 1.0  # x [visible objects within OBJECT_COUNT_RANGE]
W_MOVING = 1.0  # x [v_ego > MOVING_SPEED_MPS]
W_WEDGE = 1.0  # x [at least one drawn radar wedge]
W_VISIBILITY = 0.5  # x (mean nuScenes visibility bin) / 4
MIN_POINTS_PER_BAND = 20
OBJECT_COUNT_RANGE: tuple[int, int] = (4, 25)  # inclusive
MOVING_SPEED_MPS = 0.5


# --- Section 1 (v1.2): clutter evidence per zone ---------------------------------------------
CLUTTER_MIN_PTS = 10
"""A zone holds clutter when at least this many drawn LiDAR points inside no annotation box fall in
it (the detection schema's sparse bound, LIDAR_DENSITY_EDGES[0])."""
CLUTTER_WLH_FACTOR = 1.1
"""A drawn point inside an annotation box scaled by this factor (devkit points_in_box wlh_factor) is
not clutter."""

# --- Section 7 (v1.2): the evaluation action mix ------------------------------------------------
ACTION_MIXES: tuple[str, ...] = ("paper", "even")
DEFAULT_ACTION_MIX = "paper"
PAPER_EB_RECORDS = 161
PAPER_Q5_RECORDS = 288
"""The paper's Q5 mix: 161 of its 288 decision records are EMERGENCY_BRAKE."""

# --- Section 10 (v1.2): scene bootstrap -----------------------------------------------------------
BOOTSTRAP_UNIT = "scene"
FEW_CLUSTERS = 10
"""Fewer scenes than this: the interval is reported and flagged `few_clusters`."""
BOOTSTRAP_MAX_SKIPPED = 0.05
"""More than this share of resamples with the metric undefined makes its interval null."""

# --- Section 12 (v1.2): constant reference baselines ---------------------------------------------
CONSTANT_BASELINES: tuple[str, ...] = ("maintain", "emergency_brake", "all_occupied", "ttc_inf")

# --- Section 10/11: the judge's scale and (v1.2) records the judge did not score ------------------
JUDGE_SCORE_MIN = 1
JUDGE_SCORE_MAX = 5
"""A verdict's score is an integer 1-5; a record's composite is its enforced score / 5."""
JUDGE_ERROR_POLICIES: tuple[str, ...] = ("null", "min")

# --- Section 14 (v1.2): temporal configs and outcome-grounded actions -----------------------------
TEMPORAL_K = 3
"""BEV images per stage2-temporal record (t - 1.0 s, t - 0.5 s, t at 2 Hz), pinned in the card."""
TEMPORAL_CONFIG = "stage2-temporal"
"""The temporal config: its own config, not a variant of stage2 (variants: `stage2-temporal-<v>`)."""
TEMPORAL_ID_PREFIX = "s2t-"
TEMPORAL_QUESTION_TYPES: tuple[str, ...] = ("track_closing", "zone_history", "decision_confirmed")
OUTCOME_HORIZON_S = 3.0
"""H: the MAINTAIN outcome is followed this far past t."""
OUTCOME_STEP_S = 0.1
"""The outcome is checked at every multiple of this up to H (t itself excluded)."""
OUTCOME_SLACK_S = 0.25
"""A record is scored when its scene has a keyframe at or after t + H - this."""
OUTCOME_STATUSES: tuple[str, ...] = ("conflict", "clear", "rear_conflict", "unscored")
EGO_LENGTH_M = 4.1
EGO_WIDTH_M = 1.8
EGO_REAR_OVERHANG_M = 0.8
"""The ego footprint's rear edge lies this far behind the ego origin (the rear axle)."""
OUTCOME_WIDEN_M = 0.5
"""The ego footprint is widened by this on each side (left and right) for the outcome check."""
STRAIGHT_YAW_RATE_RPS = 1e-3
"""Below this |yaw rate| the MAINTAIN outcome drives straight."""
TRACK_MIN_SPEED_MPS = 0.5
"""T2 zone_history is asked only of objects moving at least this fast at t."""
TTC_CLOSING_MIN_MPS = MIN_CLOSING_SPEED_MPS
"""T1: TTC = d(t) / closing when closing exceeds this, else inf (section 3's rule)."""
