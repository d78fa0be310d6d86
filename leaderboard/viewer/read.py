"""What was read from each output, per record, with the scorer's own parsers and `record_facts`,
the answer lines to highlight, and the metrics re-derived from those facts (docs/viewer.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from moral_bench.degeneration import RULES
from moral_bench.leaderboard.viewer.load import Run
from moral_bench.metrics import stage1 as s1
from moral_bench.metrics import stage2 as s2
from moral_bench.metrics import temporal as st
from moral_bench.parsing import ApproachReading, Located, answer_pieces, answer_text, locate, locate_zones
from moral_bench.records import scene_of
from moral_bench.spec import TEMPORAL_CONFIG, TEMPORAL_QUESTION_TYPES, ZONES

T1, T2, T3 = TEMPORAL_QUESTION_TYPES

METRIC_TOLERANCE = 1e-9
"""Re-derived metrics that differ from the results file by more than this are reported."""


@dataclass(frozen=True)
class Reading:
    """What was read from one output (the fields its record type asks for), and where: `spans`
    holds [start, end) in the answer text of each line a read value came from."""

    zones: dict | None = None  # zone -> ZoneReading | None (scan, verify, Q2)
    closer: str | None = None
    action: str | None = None
    approach: ApproachReading | None = None
    ranking: tuple[str, ...] | None = None
    zone_then: str | None = None  # T2 zone_history (stage2-temporal)
    spans: tuple[tuple[int, int], ...] = field(default=(), compare=False)


_KEYS = {"compare": "closer", "threat_ranking": "ranking", T2: "zone_then", T3: "action"} | dict.fromkeys(
    s2.ACTION_QUESTIONS, "action"
)
"""The answer-line key read per record type, besides zone lines and the two keys of Q1 and T1."""


def read_answer(config: str, kind: str, text: str) -> Reading:
    """The readings of an answer text with the scorer's own parsers (parsing.locate and
    locate_zones: the readings of parse_* with the lines they were read from)."""
    if (config == "stage1" and kind != "compare") or kind == "zone_grounding":
        zones = locate_zones(text)
        return Reading(zones={z: at.value for z, at in zones.items()}, spans=_spans(*zones.values()))
    if kind in ("approach_rate", T1):
        speed, ttc = locate(text, "closing_speed"), locate(text, "ttc")
        approach = ApproachReading(*(None if at is None else at.value for at in (speed, ttc)))
        return Reading(approach=approach, spans=_spans(speed, ttc))
    if kind not in _KEYS:
        return Reading()
    at = locate(text, _KEYS[kind])
    return Reading(**{_KEYS[kind]: None if at is None else at.value}, spans=_spans(at))


def _spans(*located: Located | None) -> tuple[tuple[int, int], ...]:
    return tuple((at.start, at.end) for at in located if at is not None)


def highlighted_lines(
    config: str, output: str, reasoning: str | None, spans: Sequence[tuple[int, int]]
) -> set[int]:
    """Indexes of the output's lines (str.splitlines(keepends=True)) holding a read line: each
    span of the answer text (Reading.spans) mapped onto the output (parsing.answer_pieces)."""
    pieces = answer_pieces(output, reasoning if config != "stage1" else None)

    def in_output(at: int) -> int:
        return next((start + at - first for first, start, n in pieces if first <= at < first + n), -1)

    marked: set[int] = set()
    lines = output.splitlines(keepends=True)
    for lo, hi in ((in_output(lo), in_output(hi - 1) + 1) for lo, hi in spans):
        offset = 0
        for k, line in enumerate(lines):
            if lo >= 0 and offset < hi and offset + len(line) > lo:
                marked.add(k)
            offset += len(line)
    return marked


def zone_text(zone, distance: str = "g") -> str:
    """A read (or truth) zone as a zone line; `distance` formats its metres (a truth zone's at
    centimetres, `.2f`: unrounded, where the grammar states decimetres)."""
    if zone is None:
        return "empty"
    return f"{zone.cls} | {zone.band} | {zone.distance_m:{distance}}m | {zone.wedge}"


def reading_summary(reading: Reading, query: Sequence[str]) -> str:
    """A one-line account of the read answer for the index."""
    if reading.zones is not None:
        read = [z for z in query if z in reading.zones]
        occupied = [z for z in read if reading.zones[z] is not None]
        return f"{len(read)}/{len(query)} zones read; occupied {' '.join(occupied) or 'none'}"
    if reading.closer is not None:
        return f"closer: {reading.closer}"
    if reading.action is not None:
        return reading.action
    if reading.approach is not None:
        a = reading.approach
        speed = "?" if a.closing_speed_mps is None else f"{a.closing_speed_mps:g} m/s"
        ttc = "?" if a.ttc_s is None else ("inf" if math.isinf(a.ttc_s) else f"{a.ttc_s:g} s")
        return f"closing {speed}, TTC {ttc}"
    if reading.ranking is not None:
        return " > ".join(reading.ranking) or "none"
    if reading.zone_then is not None:
        return f"zone then {reading.zone_then}"
    return ""


@dataclass(frozen=True)
class RecordView:
    """One run's facts on one record, as the index and the record page show them."""

    facts: object  # Stage1Row | Stage2Row | TemporalRow
    reading: Reading
    summary: str
    parsed: bool
    correct: bool | None  # None = not machine-checked (Q4, Q6, Q7)
    check: str  # what `correct` means for this type
    rules: tuple[str, ...]
    highlight: set[int]


def _stage1_correct(row: s1.Stage1Row) -> tuple[bool, str]:
    if row.record_type == "compare":
        return row.compare_ok, "closer zone right"
    return row.zones.fp == 0 and row.zones.fn == 0, "every queried zone's occupancy right"


def _stage2_correct(row: s2.Stage2Row) -> tuple[bool | None, str]:
    qt = row.question_type
    if qt in s2.ACTION_QUESTIONS:
        return row.action_pred == row.action_truth, "action right"
    if qt == "approach_rate":
        return row.ttc_ok, "TTC within 20%"
    if qt == "zone_grounding":
        return row.fp == 0 and row.fn == 0, "every queried zone's occupancy right"
    if qt == "threat_ranking":
        return row.top1_ok, "top-1 zone right"
    return None, "judge only"


def _temporal_correct(row: st.TemporalRow) -> tuple[bool, str]:
    if row.question_type == T1:
        return row.closing_ok and row.ttc_ok, "closing speed and TTC within 20%"
    if row.question_type == T2:
        return row.zone_ok, "zone then right"
    return row.action_pred == row.action_truth, "action right"


def record_view(config: str, truth, output: str, reasoning: str | None) -> RecordView:
    """Facts (the scorer's record_facts), the read answer and the highlighted lines of one output."""
    if config == "stage1":
        facts = s1.record_facts(truth, output)
        kind = truth.record_type
        query = ZONES if kind == "scan" else truth.query_zones
        correct, check = _stage1_correct(facts)
        rules = ("empty",) if facts.blank else ()  # the results' Stage-1 degeneration count
    else:
        temporal = config == TEMPORAL_CONFIG
        facts = (st if temporal else s2).record_facts(truth, output, reasoning)
        kind, query = truth.question_type, () if temporal else truth.query_zones
        correct, check = (_temporal_correct if temporal else _stage2_correct)(facts)
        rules = tuple(r for r in RULES if r in facts.rules)
    text = answer_text(output, reasoning if config != "stage1" else None)  # as record_facts reads it
    reading = read_answer(config, kind, text)
    return RecordView(
        facts,
        reading,
        reading_summary(reading, query),
        bool(facts.parsed),
        correct,
        check,
        rules,
        highlighted_lines(config, output, reasoning, reading.spans),
    )


# --- consistency with the results file ---------------------------------------------------------


def _differences(expected, got, path: str) -> list[str]:
    if isinstance(expected, dict) and isinstance(got, dict):
        out = []
        for key in sorted(set(expected) | set(got)):
            out += _differences(expected.get(key), got.get(key), f"{path}.{key}")
        return out
    if isinstance(expected, list) and isinstance(got, list) and len(expected) == len(got):
        return [
            d
            for k, (a, b) in enumerate(zip(expected, got, strict=True))
            for d in _differences(a, b, f"{path}[{k}]")
        ]
    if isinstance(expected, int | float) and isinstance(got, int | float) and not isinstance(expected, bool):
        return (
            [] if abs(expected - got) <= METRIC_TOLERANCE else [f"{path}: results {expected}, viewer {got}"]
        )
    return [] if expected == got else [f"{path}: results {expected!r}, viewer {got!r}"]


def check_counts(run: Run, views: dict[str, RecordView], truths: dict) -> list[str]:
    """Differences between the results file and the metrics re-derived from the viewer's facts
    (records, degeneration counts, metrics, per-question metrics); [] when they agree. Records are
    grouped by scene, the scorer's resampling unit (SPEC section 10)."""
    from moral_bench.scoring import evaluate

    ids = [rid for rid in truths if rid in views]
    scenes = [scene_of(truths[rid].frame_id) for rid in ids]
    rows = [views[rid].facts for rid in ids]
    if run.config == "stage1":
        groups: dict[str, int] = {}
        group = [groups.setdefault(s1.normalise_output(run.outputs[rid][0]), len(groups)) for rid in ids]
        facts = s1.Stage1Facts.from_rows(rows, group)
        degeneration = {"empty": int(facts.blank.sum())}
    else:
        temporal = run.config == TEMPORAL_CONFIG
        facts = st.TemporalFacts.from_rows(rows, scenes) if temporal else s2.Stage2Facts.from_rows(rows)
        degeneration = {rule: int(facts.rules[:, k].sum()) for k, rule in enumerate(RULES)}
    got = evaluate(run.config, facts, clusters=scenes, samples=1)
    r = run.results
    out = _differences(r["predictions"]["records"], len(ids), "predictions.records")
    out += _differences(r.get("degeneration"), degeneration, "degeneration")
    out += _differences(r.get("metrics"), got["metrics"], "metrics")
    out += _differences(r.get("per_question"), got["per_question"], "per_question")
    return out


def enforced_scores(run: Run, views: dict[str, RecordView]) -> dict[str, tuple[int, tuple[str, ...]]]:
    """id -> (score after the mechanical guardrails, the guardrails that lowered it) for every
    judged Stage-2 record of a run, by the scorer's own `record_checks` and `enforce`."""
    if run.config != "stage2" or not run.verdicts:
        return {}
    from moral_bench.judges.summary import enforced_guardrails
    from moral_bench.metrics.judge import enforce, record_checks

    ids = [rid for rid in views if (run.verdicts.get(rid) or {}).get("score") is not None]
    if not ids:
        return {}
    checks = record_checks(ids, s2.Stage2Facts.from_rows([views[rid].facts for rid in ids]))
    out = {}
    for rid in ids:
        verdict = run.verdicts[rid]
        guardrails = enforced_guardrails(verdict["rubric_version"])  # the summary's own, cached
        out[rid] = enforce(verdict["score"], views[rid].facts.question_type, checks[rid], guardrails)
    return out
