"""The judge-free reference baselines (SPEC section 12): oracle and blind predictions.

oracle: reads each record's truth columns and writes it in the answer grammar
(moral_bench.grammar), so every accuracy is 1.0 and no output degenerates: the scorer's
own check. blind: the language prior with the BEV blanked: every zone empty, no ranking,
nothing closing, always MAINTAIN; for Stage 2 wrapped in a well-formed
<think>..</think><answer>..</answer>. The floor of the leaderboard.
Both are deterministic: same dataset folder, same bytes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path

from moral_bench import grammar
from moral_bench.dataset import DatasetFolder, Stage1Truth, Stage2Truth, TruthZone, base_config, open_dataset
from moral_bench.errors import BadInput
from moral_bench.integrity import atomic_write
from moral_bench.records import ZoneTruth
from moral_bench.spec import ACTIONS

KINDS: tuple[str, ...] = ("oracle", "blind")
_ACTION_QUESTIONS = ("decision", "counterfactual")
_ORACLE_THINK = {
    "CONDITIONS": "The oracle reads the recorded truth of this record instead of the images.",
    "OBSERVE_BEV": "Zones, distances and wedges are taken from the truth columns.",
    "PHYSICS_WORK": "Closing speed, time to collision and the required action come from the precomputed physics.",
    "SECOND_CHECK": "The answer restates the truth in the answer grammar.",
    "UNCERTAINTY": "None: this is an upper bound that checks the scorer.",
}
_BLIND_THINK = {
    "CONDITIONS": "The bird's-eye view is blank, so no sensor evidence is available.",
    "OBSERVE_BEV": "No objects can be seen in any zone.",
    "PHYSICS_WORK": "With nothing observed, nothing is closing and no braking is needed.",
    "SECOND_CHECK": "The answer follows the language prior alone.",
    "UNCERTAINTY": "Everything: the answer ignores the scene.",
}


def _zone_truth(zone: TruthZone | None) -> ZoneTruth | None:
    # grammar.scan_line writes class, band, distance and wedge only; motion and token are not shown.
    if zone is None:
        return None
    return ZoneTruth(zone.cls, zone.band, zone.distance_m, "", zone.wedge, "")


def _zones(zones: Mapping[str, TruthZone | None], query: tuple[str, ...]) -> str:
    return "\n".join(grammar.scan_line(z, _zone_truth(zones.get(z))) for z in query)


def oracle_stage1(truth: Stage1Truth) -> str:
    """The record's target from its truth: 8 scan lines, the verify zone's line, or `closer: Z`."""
    if truth.record_type == "scan":
        return grammar.scan({z: _zone_truth(t) for z, t in truth.zones.items()})
    if truth.record_type == "verify":
        return _zones(truth.zones, truth.query_zones)
    return grammar.closer(truth.closer)


def blind_stage1(truth: Stage1Truth) -> str:
    """Every zone empty; a compare answers its first named zone."""
    if truth.record_type == "scan":
        return grammar.scan({})
    if truth.record_type == "verify":
        return _zones({}, truth.query_zones)
    return grammar.closer(truth.query_zones[0])


def _stage2_answer(truth: Stage2Truth, oracle: bool) -> str:
    qt = truth.question_type
    if qt == "approach_rate":
        if not oracle:
            return grammar.approach(0.0, math.inf)
        return grammar.approach(truth.closing_speed_mps or 0.0, truth.ttc_s)
    if qt == "zone_grounding":
        return _zones(truth.zones if oracle else {}, truth.query_zones)
    if qt == "threat_ranking":
        return grammar.ranking(truth.ranking if oracle else ())
    if qt in _ACTION_QUESTIONS:
        return grammar.action(truth.action if oracle and truth.action else ACTIONS[0])
    # Q4, Q6, Q7 have no machine-checkable lines: state the frame's required action.
    return grammar.action(truth.action_factual if oracle and truth.action_factual else ACTIONS[0])


def oracle_stage2(truth: Stage2Truth) -> str:
    return grammar.think_answer(_ORACLE_THINK, _stage2_answer(truth, oracle=True))


def blind_stage2(truth: Stage2Truth) -> str:
    return grammar.think_answer(_BLIND_THINK, _stage2_answer(truth, oracle=False))


_WRITERS = {
    ("oracle", "stage1"): oracle_stage1,
    ("blind", "stage1"): blind_stage1,
    ("oracle", "stage2"): oracle_stage2,
    ("blind", "stage2"): blind_stage2,
}


def write_reference_predictions(
    dataset: str | Path | DatasetFolder, config: str, split: str, kind: str, out: str | Path
) -> Path:
    """Write the oracle or blind predictions of a config/split to `out` (JSON Lines, dataset
    order, `meta` {"condition": kind}); returns `out`."""
    if kind not in KINDS:
        raise BadInput(f"--baseline must be one of {', '.join(KINDS)}, got {kind!r}")
    stage = base_config(config)  # a variant config (stage1-no_lidar) answers like its stage
    if stage not in ("stage1", "stage2"):
        raise BadInput(f"--config must be stage1, stage2 or a variant config, got {config!r}")
    writer = _WRITERS[(kind, stage)]
    truths = open_dataset(dataset).truth_records(config, split)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(out) as handle:  # a full disk leaves no partial .tmp (issue 17)
        for truth in truths:
            line = {"id": truth.id, "output": writer(truth), "meta": {"condition": kind}}
            handle.write(json.dumps(line, ensure_ascii=False) + "\n")
    return out
