"""`moral-bench demo` end to end at a small size, with its judge step against a real local server."""

import json
from pathlib import Path

import pytest

from moral_bench.demo import DemoOptions, run_demo
from tests.fake_openai import FakeOpenAI, Reply


@pytest.mark.slow
def test_demo_runs_every_step_and_judges_through_the_endpoint(tmp_path, monkeypatch):
    monkeypatch.setenv("MORAL_BENCH_CACHE", str(tmp_path / "verdicts.sqlite"))
    verdict = json.dumps({"score": 4, "rationale": "consistent with the physics"})
    lines: list[str] = []
    with FakeOpenAI(lambda request, i: Reply(content=verdict, reasoning="checked")) as server:
        result = run_demo(
            DemoOptions(
                out=tmp_path / "demo",
                scenes=3,
                samples_per_scene=4,
                workers=1,
                tiny_max_new_tokens=2,
                judge_url=server.base_url,
                judge_model=server.model,
                progress=False,
            ),
            log=lines.append,
        )
        judge_requests = len(server.requests)
    log = "\n".join(lines)
    assert "coverage over 12 keyframes" in log and "load_dataset(" in log
    assert result.page.is_file() and "<table" in result.page.read_text()
    docs = {p.name: json.loads(p.read_text()) for p in result.results}
    assert sorted(docs) == sorted(
        [f"{run}.{c}.json" for run in ("oracle", "blind", "tiny-B") for c in ("stage1", "stage2")]
        + [f"{run}.stage2-temporal.json" for run in ("oracle", "blind", "pixel-reader")]
    )  # the build is a --temporal one: its config scored for the floors and the pixel reader
    assert docs["oracle.stage2-temporal.json"]["metrics"]["balanced_accuracy"] == 1.0
    assert "### Temporal." in (result.page.parent / "tables.md").read_text()
    assert docs["oracle.stage1.json"]["metrics"]["zone_f1"] == 1.0
    assert docs["oracle.stage2.json"]["metrics"]["action_accuracy"] == 1.0
    assert docs["blind.stage1.json"]["metrics"]["zone_recall"] == 0.0
    # Every stage-2 run is judged: 3 runs x the test split's stage-2 records, each verdict 4/5.
    n_stage2 = docs["oracle.stage2.json"]["predictions"]["records"]
    assert judge_requests == 3 * n_stage2
    for run in ("oracle", "blind", "tiny-B"):
        judge = docs[f"{run}.stage2.json"]["judge"]
        assert judge["raw"]["composite"] == 4 / 5 and judge["raw"]["judge_avg"] == 4.0
        assert judge["judge_errors"] == 0
        # Guardrails after the verdict (SPEC 11, rubric v2), every verdict 4: broken output -> 1,
        # else a wrong or unread Q5/Q8 action -> 2, else tags out of order -> 3.
        assert judge["composite"] == _enforced_total(docs[f"{run}.stage2.json"]) / n_stage2 / 5, run
    assert docs["oracle.stage2.json"]["judge"]["adjusted"] == 0  # the oracle is never lowered
    assert docs["tiny-B.stage2.json"]["judge"]["adjusted"] > 0  # a random model's outputs are degenerate
    assert docs["oracle.stage1.json"]["judge"] is None
    # The robustness step: the pixel reader on the clean and both variant configs of each stage,
    # its rows of variant - clean printed.
    assert sorted(p.name for p in result.robustness) == sorted(
        f"pixel-reader.{c}.json"
        for s in ("stage1", "stage2", "stage2-temporal")
        for c in (s, f"{s}-no_lidar", f"{s}-lidar_8beam")
    )  # the temporal config's variants too (the build is a --temporal one)
    table = result.robustness_table
    assert "| pixel-reader | zone_f1 |" in table and "no_lidar" in table and "lidar_8beam" in table
    assert "Table VIII-c." in table and "| pixel-reader | closing_within_20pct |" in table


_BROKEN = {"empty", "non_english", "repetition_loop", "missing_answer", "unclosed_answer", "unclosed_think"}


def _enforced_total(results: dict) -> int:
    """The sum of the enforced scores of a run judged 4 on every record, from its outputs read by
    the scorer's own per-record facts and the guardrail rules of SPEC section 11 written out here."""
    from moral_bench.dataset import open_dataset
    from moral_bench.metrics.stage2 import ACTION_QUESTIONS, record_facts

    truths = {t.id: t for t in open_dataset(results["dataset"]["path"]).truth_records("stage2", "test")}
    total = 0
    for line in Path(results["predictions"]["path"]).read_text(encoding="utf-8").splitlines():
        pred = json.loads(line)
        facts = record_facts(truths[pred["id"]], pred["output"], pred.get("reasoning"))
        wrong = facts.question_type in ACTION_QUESTIONS and facts.action_pred != facts.action_truth
        if facts.rules & _BROKEN:
            total += 1
        elif wrong:
            total += 2
        else:
            total += 3 if "tags_out_of_order" in facts.rules else 4
    return total
