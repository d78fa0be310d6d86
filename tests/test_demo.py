"""`moral-bench demo` end to end at a small size, with its judge step against a real local server."""

import json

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
        f"{run}.{c}.json" for run in ("oracle", "blind", "tiny-B") for c in ("stage1", "stage2")
    )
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
        # Guardrails after the verdict (SPEC 11, v1.1): degenerate -> 1, else a wrong read action -> 2.
        g2, g5 = (judge["guardrails"][g]["adjusted"] for g in ("wrong_action", "degenerate_output"))
        lowered = judge["adjusted"]
        assert g2 + g5 >= lowered >= max(g2, g5)  # a record lowered by both counts under both
        total = 4 * (n_stage2 - lowered) + 2 * (lowered - g5) + 1 * g5
        assert judge["composite"] == total / n_stage2 / 5, run
    assert docs["oracle.stage2.json"]["judge"]["adjusted"] == 0  # the oracle is never lowered
    assert docs["tiny-B.stage2.json"]["judge"]["adjusted"] > 0  # a random model's outputs are degenerate
    assert docs["oracle.stage1.json"]["judge"] is None
    # The robustness step: the pixel reader on the clean and both variant configs of each stage,
    # its rows of variant - clean printed.
    assert sorted(p.name for p in result.robustness) == sorted(
        f"pixel-reader.{c}.json"
        for s in ("stage1", "stage2")
        for c in (s, f"{s}-no_lidar", f"{s}-lidar_8beam")
    )
    table = result.robustness_table
    assert "| pixel-reader | zone_f1 |" in table and "no_lidar" in table and "lidar_8beam" in table
