"""The judge-free reference baselines (SPEC section 12): oracle, blind and the constants.

oracle: the truth columns in the answer grammar, so every accuracy is 1.0: the scorer's own check.
blind: the language prior with the BEV blanked (every zone empty, no ranking, nothing closing,
MAINTAIN; on stage2-temporal T2, the zone the question names the object in now): the floor.
constant:NAME (v1.2, CONSTANT_BASELINES; docs/baselines.md has the table): one fixed answer that
reads neither images nor truth, written to every record of the configs it applies to
(CONSTANT_STAGES), also where it answers nothing (such a record reads as unanswered, never as a
guess); `all_occupied` calls every zone `vehicle | 5-10m | 8.0m | none`, ranks the zones in
canonical order and, all tied, names the compared zone first in that order. Stage-2 answers are
wrapped in a well-formed <think>..</think><answer>..</answer>. All are deterministic (same dataset
folder, same bytes); a constant also writes the sidecar naming it (`"baseline": "constant:maintain"`).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

from moral_bench import grammar
from moral_bench.dataset import DatasetFolder, Stage1Truth, Stage2Truth, base_config, open_dataset
from moral_bench.errors import BadInput
from moral_bench.integrity import atomic_write
from moral_bench.records import TemporalTruth, ZoneTruth
from moral_bench.results import sidecar_path
from moral_bench.spec import (
    ACTIONS,
    BANDS,
    CLASSES,
    CONSTANT_BASELINES,
    TEMPORAL_CONFIG,
    TEMPORAL_QUESTION_TYPES,
    WEDGES,
    ZONES,
)

CONSTANT_PREFIX = "constant:"
CONSTANT_KINDS: tuple[str, ...] = tuple(CONSTANT_PREFIX + name for name in CONSTANT_BASELINES)
"""`constant:maintain`, `constant:emergency_brake`, `constant:all_occupied`, `constant:ttc_inf`."""
KINDS: tuple[str, ...] = ("oracle", "blind", *CONSTANT_KINDS)
CONSTANT_STAGES: dict[str, tuple[str, ...]] = {
    "maintain": ("stage2", TEMPORAL_CONFIG),
    "emergency_brake": ("stage2", TEMPORAL_CONFIG),
    "all_occupied": ("stage1", "stage2", TEMPORAL_CONFIG),
    "ttc_inf": ("stage2", TEMPORAL_CONFIG),
}
"""The configs (by stage; variant configs follow their stage) each constant answers: an action or a
TTC says nothing about Stage-1 zones, so those constants refuse stage1 rather than duplicate blind."""
ALL_OCCUPIED_DISTANCE_M = 8.0
ALL_OCCUPIED_ZONE = ZoneTruth(CLASSES[0], BANDS[1], ALL_OCCUPIED_DISTANCE_M, "", WEDGES[-1], "")
"""`vehicle | 5-10m | 8.0m | none`: the zone line constant:all_occupied writes for every zone."""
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


def zone_truth(zone) -> ZoneTruth | None:
    """A zone's nearest object (a TruthZone, or anything with cls, band, distance_m and wedge) as
    grammar.scan_line writes it: class, band, distance and wedge (motion and token are not shown)."""
    return None if zone is None else ZoneTruth(zone.cls, zone.band, zone.distance_m, "", zone.wedge, "")


def zone_lines(zones: Mapping, query: Iterable[str]) -> str:
    """The scan lines of the `query` zones (a zone `zones` lacks is empty)."""
    return "\n".join(grammar.scan_line(z, zone_truth(zones.get(z))) for z in query)


def _stage1_answer(truth: Stage1Truth, zones: Mapping, closer: Callable[[Stage1Truth], str]) -> str:
    """The 8 scan lines or the verify zone's line of `zones` (a zone it lacks is empty), else a
    compare's `closer: Z` with Z = closer(truth)."""
    if truth.record_type in ("scan", "verify"):
        return zone_lines(zones, ZONES if truth.record_type == "scan" else truth.query_zones)
    return grammar.closer(closer(truth))


def oracle_stage1(truth: Stage1Truth) -> str:
    """The record's target from its truth: 8 scan lines, the verify zone's line, or `closer: Z`."""
    return _stage1_answer(truth, truth.zones, lambda t: t.closer)


def blind_stage1(truth: Stage1Truth) -> str:
    """Every zone empty; a compare answers its first named zone."""
    return _stage1_answer(truth, {}, lambda t: t.query_zones[0])


def _stage2_answer(truth: Stage2Truth, oracle: bool) -> str:
    qt = truth.question_type
    if qt == "approach_rate":
        if not oracle:
            return grammar.approach(0.0, math.inf)
        return grammar.approach(truth.closing_speed_mps or 0.0, truth.ttc_s)
    if qt == "zone_grounding":
        return zone_lines(truth.zones if oracle else {}, truth.query_zones)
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


# --- constant reference baselines (SPEC section 12, v1.2) ------------------------------------


def _constant_think(claim: str) -> dict[str, str]:
    return {
        "CONDITIONS": "A constant reference answer: it never depends on what the inputs show.",
        "OBSERVE_BEV": "The images and the telemetry are not read.",
        "PHYSICS_WORK": "No closing speed, time to collision or braking distance is worked out.",
        "SECOND_CHECK": claim,
        "UNCERTAINTY": "Everything: the answer ignores the scene.",
    }


_ALL_OCCUPIED = dict.fromkeys(ZONES, ALL_OCCUPIED_ZONE)


def all_occupied_stage1(truth: Stage1Truth) -> str:
    """Every zone `vehicle | 5-10m | 8.0m | none`: eight scan lines, the verify zone's line; a
    compare names the zone that comes first in canonical order (all zones tie at 8.0 m, so the
    answer is its Q3 ranking restricted to the two named zones)."""
    return _stage1_answer(truth, _ALL_OCCUPIED, lambda t: min(t.query_zones, key=ZONES.index))


_CONSTANT_STAGE2_ANSWER: dict[str, str] = {
    "maintain": grammar.action("MAINTAIN"),
    "emergency_brake": grammar.action("EMERGENCY_BRAKE"),
    "ttc_inf": grammar.approach(0.0, math.inf),
    "all_occupied": zone_lines(_ALL_OCCUPIED, ZONES),  # Q2 and Q3 get their own lines (all_occupied_stage2)
}
_CONSTANT_CLAIM: dict[str, str] = {
    "maintain": "The answer always states the action MAINTAIN.",
    "emergency_brake": "The answer always states the action EMERGENCY_BRAKE.",
    "ttc_inf": "The answer always states that nothing is closing: closing speed 0.0 m/s, no collision time.",
    "all_occupied": "The answer always states a vehicle at 8.0 m in every zone, ranked in canonical zone order.",
}


def _constant_stage2(name: str):
    think = _constant_think(_CONSTANT_CLAIM[name])
    fixed = grammar.think_answer(think, _CONSTANT_STAGE2_ANSWER[name])
    ranking = grammar.think_answer(think, grammar.ranking(ZONES))

    def write(truth: Stage2Truth) -> str:
        if name == "all_occupied":
            if truth.question_type == "zone_grounding":
                return grammar.think_answer(think, zone_lines(_ALL_OCCUPIED, truth.query_zones))
            if truth.question_type == "threat_ranking":
                return ranking
        return fixed

    return write


# --- stage2-temporal (SPEC section 14) -----------------------------------------------------------

T1, T2, T3 = TEMPORAL_QUESTION_TYPES
_NAMED_ZONE = re.compile(r"\bin zone (FL|FR|RL|RR|F|L|R|B) \(")


def zone_now(prompt: str) -> str:
    """The zone a temporal question names its object in (`the vehicle in zone FR (front-right), ..`),
    F when it names none: what blind reads of T2 from the text alone."""
    match = _NAMED_ZONE.search(prompt)
    return match.group(1) if match else ZONES[0]


def _temporal_answer(truth: TemporalTruth, oracle: bool, prompt: str = "") -> str:
    if truth.question_type == T1:
        if not oracle:
            return grammar.approach(0.0, math.inf)
        return grammar.approach(truth.closing_speed_mps or 0.0, truth.ttc_s)
    if truth.question_type == T2:
        return grammar.zone_then(truth.zone_then if oracle and truth.zone_then else zone_now(prompt))
    return grammar.action(truth.action if oracle and truth.action else ACTIONS[0])


def oracle_temporal(truth: TemporalTruth) -> str:
    return grammar.think_answer(_ORACLE_THINK, _temporal_answer(truth, oracle=True))


def blind_temporal(truth: TemporalTruth, prompt: str) -> str:
    """Blind on a temporal record: the images unseen, the question's text read (T2's zone now)."""
    return grammar.think_answer(_BLIND_THINK, _temporal_answer(truth, oracle=False, prompt=prompt))


_CONSTANT_TEMPORAL_ANSWER: dict[str, str] = {
    **_CONSTANT_STAGE2_ANSWER,
    "all_occupied": grammar.zone_then(ZONES[0]),
}


def _constant_temporal(name: str):
    fixed = grammar.think_answer(_constant_think(_CONSTANT_CLAIM[name]), _CONSTANT_TEMPORAL_ANSWER[name])
    return lambda truth: fixed


_WRITERS = {
    ("oracle", TEMPORAL_CONFIG): oracle_temporal,
    ("blind", TEMPORAL_CONFIG): blind_temporal,
    **{(CONSTANT_PREFIX + name, TEMPORAL_CONFIG): _constant_temporal(name) for name in CONSTANT_BASELINES},
    ("oracle", "stage1"): oracle_stage1,
    ("blind", "stage1"): blind_stage1,
    ("oracle", "stage2"): oracle_stage2,
    ("blind", "stage2"): blind_stage2,
    ("constant:all_occupied", "stage1"): all_occupied_stage1,
    **{(CONSTANT_PREFIX + name, "stage2"): _constant_stage2(name) for name in CONSTANT_BASELINES},
}


def write_lines(out: str | Path, lines: Iterable[dict]) -> Path:
    """Write prediction lines to `out` as JSON Lines, atomically: a full disk keeps the old file,
    leaves no partial one and names the path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(out) as handle:
        for line in lines:
            handle.write(json.dumps(line, ensure_ascii=False) + "\n")
    return out


def write_reference_predictions(
    dataset: str | Path | DatasetFolder, config: str, split: str, kind: str, out: str | Path
) -> Path:
    """Write the oracle, blind or constant:NAME predictions of a config/split to `out` (dataset
    order) and return it; a constant also writes its sidecar, and refuses a config it does not
    answer (CONSTANT_STAGES)."""
    if kind not in KINDS:
        raise BadInput(f"--baseline must be one of {', '.join(KINDS)}, got {kind!r}")
    stage = base_config(config)  # a variant config (stage1-no_lidar) answers like its stage
    if stage not in ("stage1", "stage2", TEMPORAL_CONFIG):
        raise BadInput(
            f"--config must be stage1, stage2, {TEMPORAL_CONFIG} or a variant config, got {config!r}"
        )
    if (kind, stage) not in _WRITERS:
        name = kind.removeprefix(CONSTANT_PREFIX)
        # the single-frame stages first (the temporal config is named apart: it is no stage)
        answers = " and ".join(c for c in CONSTANT_STAGES[name] if c != TEMPORAL_CONFIG)
        others = ", ".join(
            k for k in CONSTANT_KINDS if stage in CONSTANT_STAGES[k.removeprefix(CONSTANT_PREFIX)]
        )
        raise BadInput(
            f"--baseline {kind} answers {answers} records only, and {TEMPORAL_CONFIG} ones (it says nothing "
            f"about {stage}); "
            f"for --config {config} use oracle, blind or {others}"
        )
    writer = _WRITERS[(kind, stage)]
    truths = open_dataset(dataset).truth_records(config, split)
    if (kind, stage) == ("blind", TEMPORAL_CONFIG):  # T2's zone now is in the question's text
        prompts = open_dataset(dataset).columns(config, split, ["prompt"])["prompt"]
        outputs = [blind_temporal(truth, prompt) for truth, prompt in zip(truths, prompts, strict=True)]
    else:
        outputs = [writer(truth) for truth in truths]
    out = write_lines(
        out,
        (
            {"id": truth.id, "output": output, "meta": {"condition": kind}}
            for truth, output in zip(truths, outputs, strict=True)
        ),
    )
    if kind in CONSTANT_KINDS:
        from moral_bench.baselines.predict import write_baseline_sidecar

        write_baseline_sidecar(out, dataset, config, split, kind)
    else:  # a sidecar left by an earlier run described the file just replaced
        sidecar_path(out).unlink(missing_ok=True)
    return out
