"""From verdicts.jsonl rows to the scorer's `JudgeVerdicts`, and the rubric's enforced guardrails.

The composite and the mechanical guardrails are arithmetic on data and live in the core
(moral_bench.metrics.judge, SPEC sections 10 and 11); what needs the judge's own files (the
rubric, a verdict file, a dataset split's truth) stays here.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping

from moral_bench.errors import BadInput
from moral_bench.judges.rubric import load_rubric
from moral_bench.metrics import judge as judge_metrics
from moral_bench.metrics.judge import (
    ENFORCED_GUARDRAILS,
    Guardrail,
    JudgeVerdicts,
    RecordCheck,
    VerdictScore,
    record_checks,
)
from moral_bench.spec import RUBRIC_VERSION


@functools.cache
def enforced_guardrails(rubric_version: str) -> tuple[Guardrail, ...]:
    """The guardrails of a rubric that are enforced after the verdict (SPEC section 11: (2), (5)
    and (6)), in id order; BadInput when the rubric lacks one or gives it another effect."""
    by_id = {g.id: g for g in load_rubric(rubric_version).guardrails}
    out = []
    for gid, (_, effect, _) in ENFORCED_GUARDRAILS.items():
        g = by_id.get(gid)
        if g is None or g.effect != effect:
            raise BadInput(
                f"rubric v{rubric_version}: guardrail {gid} must exist with effect {effect} to be "
                "enforced after the verdict (SPEC section 11)"
            )
        out.append(g)
    return tuple(out)


def rubric_guardrail_settings(rubric_version: str = RUBRIC_VERSION) -> dict:
    """The enforced guardrails of a rubric version as data (metrics.judge.guardrail_settings)."""
    return judge_metrics.guardrail_settings(enforced_guardrails(rubric_version))


def judge_verdicts(
    rows: Iterable[Mapping], judge_errors: str = "null", enforced: bool = True
) -> JudgeVerdicts:
    """verdicts.jsonl rows as the scorer's JudgeVerdicts: one judge model and rubric version (else
    BadInput), no id twice, the rubric's enforced guardrails (none with `enforced` false)."""
    rows = list(rows)
    models = sorted({r["judge_model"] for r in rows})
    rubrics = sorted({r["rubric_version"] for r in rows})
    if len(models) > 1 or len(rubrics) > 1:
        raise BadInput(
            f"verdicts mix judge models {models} / rubric versions {rubrics}: a composite needs one judge; "
            "judge again with one --judge-model"
        )
    scores: dict[str, VerdictScore] = {}
    for r in rows:
        if r["id"] in scores:
            raise BadInput(f"verdicts: duplicate id {r['id']!r}")
        scores[r["id"]] = VerdictScore(r["score"], r["error"])
    version = rubrics[0] if rubrics else RUBRIC_VERSION
    return JudgeVerdicts(
        models[0] if models else None,
        rubrics[0] if rubrics else None,
        scores,
        enforced_guardrails(version) if enforced else (),
        judge_errors,
    )


def checks_for_outputs(
    dataset, split: str, outputs: Mapping[str, tuple[str, str | None]]
) -> dict[str, RecordCheck]:
    """RecordChecks of Stage-2 outputs (id -> (output, reasoning)) against a dataset split's
    truth, by the scorer's own record facts (what `moral-bench judge` enforces with)."""
    from moral_bench.dataset import open_dataset
    from moral_bench.metrics import stage2 as s2

    truths = {t.id: t for t in open_dataset(dataset).truth_records("stage2", split) if t.id in outputs}
    ids = list(outputs)
    missing = [rid for rid in ids if rid not in truths]
    if missing:
        raise BadInput(f"stage2/{split}: no record {missing[0]!r} to check the guardrails against")
    rows = [s2.record_facts(truths[rid], *outputs[rid]) for rid in ids]
    return record_checks(ids, s2.Stage2Facts.from_rows(rows)) if rows else {}


def summarize(
    verdicts: Iterable[Mapping],
    question_types: Mapping[str, str],
    checks: Mapping[str, RecordCheck] | None = None,
    judge_errors: str = "null",
) -> dict:
    """The results' judge block of verdicts.jsonl rows (metrics.judge.judge_block): the guardrails
    enforced with `checks` (id -> RecordCheck of every scored record), none without."""
    chosen = judge_verdicts(verdicts, judge_errors, enforced=checks is not None)
    return judge_metrics.judge_block(chosen, question_types, checks).block
