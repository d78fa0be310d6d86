"""What every column of the dataset card's configs means (`COLUMN_DOCS`, one entry per feature of
builders/folder.py, in its order; tests/test_folder.py holds the two together): the card's
column tables are rendered from it (builders/card.py)."""

from __future__ import annotations

from collections.abc import Mapping

from moral_bench.spec import CAMERA_CHANNELS, QUESTION_TYPES, TEMPORAL_CONFIG, TEMPORAL_QUESTION_TYPES

_COMMON_DOCS = {
    "id": "Record id, unique and stable across rebuilds (`s1-<sample_token>-<type>-<k>` / "
    "`s2-<sample_token>-<question_type>-<k>`).",
    "frame_id": "Keyframe id `<scene>_<k:03d>`, k = keyframe index in its scene; joins to `frames`.",
    "sample_token": "nuScenes sample token of the keyframe.",
    "scene": "nuScenes scene name (e.g. `scene-0061`); a scene lies in exactly one split.",
    "telemetry": "Ego telemetry text shown to the student: speed, heading, yaw rate, steering.",
    "prompt": "The full student prompt (instructions, telemetry and the question).",
    "target": "The training target in the answer grammar of SPEC sections 6/7.",
}

COLUMN_DOCS: Mapping[str, Mapping[str, str]] = {
    "stage1": {
        **_COMMON_DOCS,
        "record_type": "ClassLabel scan | verify | compare (SPEC section 6).",
        "bev": "The 896 x 896 RGB BEV image (renderer v1, PNG).",
        "query_zones": "Zones the prompt asks about: all 8 (scan), one (verify), two (compare).",
        "truth_zones": "Image truth of all 8 zones in canonical order: the nearest object the BEV image "
        "shows (at least one drawn LiDAR point in its box, or a drawn radar wedge within 2 m), its "
        "class, distance band, distance (m, float64, unrounded) and associated radar wedge; nulls "
        "for a zone where the image shows nothing.",
        "truth_closer": "compare only: the zone whose nearest object is closer; null otherwise.",
        "truth_clutter": "Clutter evidence of all 8 zones in canonical order (the same for every record "
        "of a frame): clutter_pts, the drawn LiDAR points of the zone (by each point's own bearing) "
        "inside no annotation box scaled by 1.1 (walls, poles, trunks: drawn like road users, counted "
        "by no truth), and clutter_nearest_m, the 2-D distance (m) of the nearest of them, null when "
        "none. A zone holds clutter from 10 points; a truth-empty zone that holds clutter is where a "
        "reader must reject what it sees.",
    },
    "stage2": {
        **_COMMON_DOCS,
        "question_type": "ClassLabel of the eight question types: " + ", ".join(QUESTION_TYPES) + ".",
        "bev": "The 896 x 896 RGB BEV image (renderer v1, PNG).",
        "cam_front": "CAM_FRONT image, the JPEG bytes as stored in the source.",
        "question": "The question text (also inside `prompt`).",
        "truth_action": "decision: the frame's required action; counterfactual: the action under "
        "the stated counterfactual; null for other types.",
        "truth_action_factual": "The frame's required action (SPEC section 3).",
        "truth_zones": "zone_grounding: truth of all 8 zones (as in stage1).",
        "query_zones": "zone_grounding: the zones asked about.",
        "truth_ranking": "threat_ranking: zones ordered by their most threatening object.",
        "truth_object_id": "approach_rate: the object asked about (`obj_NN`, see `frames.detections`).",
        "truth_closing_speed_mps": "approach_rate: its closing speed in m/s (positive = gap shrinks).",
        "truth_ttc_s": "approach_rate: its time to collision in s; null = infinite.",
        "counterfactual": "counterfactual: the stated change (e.g. `speed 15.0 m/s`, `wet road`).",
        "teacher": "Teacher that wrote the target chain of thought (`template` or an endpoint model).",
    },
    TEMPORAL_CONFIG: {
        **_COMMON_DOCS,
        "id": "Record id, unique and stable across rebuilds (`s2t-<sample_token>-<question_type>-<k>`).",
        "frame_id": "Keyframe id `<scene>_<k:03d>` of t, the record's current keyframe; joins to `frames` "
        "when t is a kept keyframe.",
        "telemetry": "Ego telemetry text at t shown to the student.",
        "question_type": "ClassLabel of the temporal question types: "
        + ", ".join(TEMPORAL_QUESTION_TYPES)
        + ".",
        "keyframe": "k, the index of t in its scene (a record has K - 1 keyframes before it).",
        "bev_sequence": "The K BEV images (renderer v1, PNG), oldest first: each keyframe's own sweep and "
        "radar drawn in the ego frame of t (ego-motion compensated: static structure stays put).",
        "image_offsets_s": "Each image's time minus t in seconds, from the keyframe timestamps.",
        "cam_front": "CAM_FRONT image at t, the JPEG bytes as stored in the source.",
        "question": "The question text (also inside `prompt`).",
        "truth_object_id": "track_closing / zone_history: the object asked about at t (`obj_NN`, as in stage2).",
        "truth_closing_speed_mps": "track_closing: (d(oldest) - d(t)) / the time gap, each d the distance in "
        "its own keyframe's ego frame.",
        "truth_ttc_s": "track_closing: d(t) / closing when closing > 0.1 m/s; null = infinite.",
        "truth_zone_then": "zone_history: the zone (bearing in the ego frame of t) the object held at the "
        "oldest image.",
        "truth_zone_now": "zone_history: the object's zone at t (the zone the question names it in); "
        "the answer needs the past where it differs from truth_zone_then.",
        "truth_action": "decision_confirmed: the frame action after confirmation (an EMERGENCY_BRAKE path "
        "threat not already one at the previous keyframe drops to BRAKE).",
        "truth_action_single": "decision_confirmed: the single-frame required action at t (SPEC section 3).",
        "truth_outcome": "decision_confirmed: the MAINTAIN outcome of t: conflict, clear, rear_conflict or "
        "unscored (less than 3 s of scene after t).",
        "teacher": "Teacher that wrote the target chain of thought.",
    },
    "frames": {
        "frame_id": _COMMON_DOCS["frame_id"],
        "sample_token": _COMMON_DOCS["sample_token"],
        "scene": _COMMON_DOCS["scene"],
        "split": "train | validation | test (the split of the frame's scene).",
        "bev": "The 896 x 896 RGB BEV image (renderer v1, PNG).",
        **{
            ch: f"{ch} camera image, the JPEG bytes as stored in the source (condition A)."
            for ch in CAMERA_CHANNELS
        },
        "telemetry": "Ego state: speed_mps, yaw_rate_rps, steering_deg, heading_deg, source "
        "(can_bus | ego_pose) and the telemetry text.",
        "truth_zones": "Image truth of all 8 zones (as in stage1): what the BEV image shows.",
        "world_zones": "The world of all 8 zones: the nearest visible object (LiDAR or radar points, "
        "in range), shown in the image or not; same fields as truth_zones. Where the two differ, "
        "the image hides an object that physics still counts.",
        "truth_clutter": "Clutter evidence of all 8 zones (as in stage1): drawn LiDAR points inside no "
        "annotation box scaled by 1.1, and the distance of the nearest.",
        "detections": "The 15-field anti-shortcut detections of the visible objects (SPEC section 4).",
        "physics": "Precomputed physics: required_action, dry/wet braking distances (m), zone and "
        "threat rankings, and per object closing speed, TTC (null = infinite), action, path_threat, "
        "drawn_lidar_pts (LiDAR points in its box the image draws) and image_visible.",
    },
}

OUTCOME_DOC = "decision: the keyframe's MAINTAIN outcome (SPEC 14); null for other types (--temporal only)."
