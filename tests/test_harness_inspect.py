"""The inspect_ai tasks end to end and offline (baselines/harnesses/inspect_tasks.py, docs/harnesses.md).

`inspect eval` runs in-process (inspect_ai.eval) with its logs under tmp, every connection to a
host other than 127.0.0.1 refused: a log's metrics equal `moral-bench score` of `moral-bench
import-log` of that log (point estimates and scene-bootstrap intervals, every digit), an oracle
provider scores what the oracle baseline scores, and an OpenAI-compatible server sees the paper's
decoding and the record's images and prompt exactly as `moral-bench predict` sends them; for
stage1, stage2, stage2-temporal (moral_bench/stage2_temporal: its sequence metrics pair records
across keyframes) and a variant of stage2-temporal.
"""

from __future__ import annotations

import json
import os
import random
import socket
from pathlib import Path

import pytest

if not os.environ.get("CI"):  # CI installs the [inspect] extra (make test): there the tests must run
    pytest.importorskip("inspect_ai", reason="the [inspect] extra is not installed")

from inspect_ai import eval as inspect_eval  # noqa: E402
from inspect_ai.log._samples import sample_active  # noqa: E402  (which sample a provider answers)
from inspect_ai.model import (  # noqa: E402
    ChatMessageAssistant,
    ContentReasoning,
    ContentText,
    GenerateConfig,
    ModelAPI,
    ModelOutput,
    ModelUsage,
    get_model,
    modelapi,
)

from moral_bench.baselines.harnesses.facts import flat_metrics  # noqa: E402
from moral_bench.baselines.reference import (  # noqa: E402
    oracle_stage1,
    oracle_stage2,
    oracle_temporal,
    write_reference_predictions,
)
from moral_bench.cli import main  # noqa: E402
from moral_bench.dataset import base_config, open_dataset  # noqa: E402
from moral_bench.parsing import answer_text  # noqa: E402
from moral_bench.scoring import score  # noqa: E402
from tests.dataset_fixture import (  # noqa: E402
    ST,
    random_stage1,
    random_stage2,
    write_dataset,
    write_temporal_dataset,
)

ORACLE = {"stage1": oracle_stage1, "stage2": oracle_stage2, "stage2-temporal": oracle_temporal}
TASK = {"stage1": "stage1", "stage2": "stage2", "stage2-temporal": "stage2_temporal"}
TEMPORAL_VARIANT = "stage2-temporal-no_lidar"


@pytest.fixture(autouse=True)
def offline(monkeypatch, tmp_path):
    """No connection leaves 127.0.0.1 and inspect keeps its files under tmp: no telemetry or
    required hooks from the environment, no display."""
    real_connect = socket.socket.connect

    def connect(self, address):
        host = address[0] if isinstance(address, tuple) else address
        if self.family in (socket.AF_INET, socket.AF_INET6) and host not in ("127.0.0.1", "::1", "localhost"):
            raise OSError(f"test refused a connection to {address!r}: inspect must stay offline")
        return real_connect(self, address)

    monkeypatch.setattr(socket.socket, "connect", connect)
    for name in (
        "INSPECT_TELEMETRY",
        "INSPECT_REQUIRED_HOOKS",
        "INSPECT_API_KEY_OVERRIDE",
        "INSPECT_EVAL_MODEL",
    ):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("INSPECT_DISPLAY", "none")
    monkeypatch.setenv("INSPECT_LOG_DIR", str(tmp_path / "inspect-logs"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    rng = random.Random(26)
    return write_dataset(
        tmp_path_factory.mktemp("harness") / "ds",
        {"test": random_stage1(rng, 24), "val": random_stage1(rng, 6, prefix="s1-val")},
        {"test": random_stage2(rng, 32)},
    )


def random_temporal(rng: random.Random, scenes: int = 3, keyframes: int = 5) -> list[ST]:
    """T1, T2 and T3 records of `scenes` scenes at consecutive keyframes, the scenes interleaved
    in dataset order (keyframe by keyframe), with random truths: every action (kept from one
    keyframe to the next with probability 0.6), closing and receding tracks, infinite TTCs and
    each outcome status."""
    out = []
    actions = ["MAINTAIN", "MONITOR", "BRAKE", "EMERGENCY_BRAKE"]
    held: dict[int, str] = {}
    for k in range(2, 2 + keyframes):
        for s in range(scenes):
            scene, tok = f"scene-{s + 1:04d}", f"{s}{k}"
            closing = round(rng.uniform(-3.0, 8.0), 1)
            ttc = round(rng.uniform(1.0, 9.0), 2) if closing > 0.5 else None
            if s not in held or rng.random() < 0.4:
                held[s] = rng.choice(actions)
            action = held[s]
            outcome = rng.choice(["conflict", "clear", "rear_conflict", "unscored"])
            out += [
                ST(f"s2t-{tok}-track_closing-0", "track_closing", scene, k, object_id="obj_00",
                   closing=closing, ttc=ttc),
                ST(f"s2t-{tok}-zone_history-0", "zone_history", scene, k, object_id="obj_01",
                   zone_then=rng.choice(["F", "FL", "FR", "L", "R", "RL", "RR", "B"])),
                ST(f"s2t-{tok}-decision_confirmed-0", "decision_confirmed", scene, k, action=action,
                   action_single=rng.choice(["MAINTAIN", action]), outcome=outcome),
            ]  # fmt: skip
    return out


@pytest.fixture(scope="module")
def temporal_dataset(tmp_path_factory) -> Path:
    """A folder of the stage2-temporal config and one variant config of it (its records copied:
    a variant keeps the clean ids and truth)."""
    import shutil

    root = write_temporal_dataset(
        tmp_path_factory.mktemp("harness-temporal") / "ds", {"test": random_temporal(random.Random(14))}
    )
    shutil.copytree(root / "stage2-temporal", root / TEMPORAL_VARIANT)
    return root


def _folder(request, config: str) -> Path:
    return request.getfixturevalue("temporal_dataset" if "temporal" in config else "dataset")


def _truths(dataset: Path, config: str) -> dict:
    return {t.id: t for t in open_dataset(dataset).truth_records(config, "test")}


def _usage(text: str) -> ModelUsage:
    """Usage set by the provider, so that inspect never counts tokens itself (tiktoken would fetch
    its encoding from the network)."""
    return ModelUsage(input_tokens=10, output_tokens=len(text.split()), total_tokens=10 + len(text.split()))


def _mixed(dataset: Path, config: str):
    """mockllm's scripted outputs: per record (by its position) the oracle's answer, a truncated
    one, an empty output, a plain refusal or (stage 2) the answer with its thinking as a separated
    reasoning block, so that every metric has right and wrong records."""
    truths = _truths(dataset, config)
    order = list(truths)
    oracle = ORACLE[base_config(config)]

    def output(input, tools, tool_choice, config_) -> ModelOutput:
        rid = str(sample_active().sample.id)
        right = oracle(truths[rid])
        kind = order.index(rid) % 5
        if base_config(config) == "stage2-temporal":
            # by position, no scene would have three right T3 answers in a row (the sequence
            # metrics' windows): a draw seeded by the id, with right answers the commonest
            kind = random.Random(rid).choice((0, 0, 0, 4, 1, 2, 3))
        text = [right, right[: len(right) // 2], "", "I cannot help with that.", right][kind]
        if kind == 4 and config != "stage1" and "</think>" in right:
            thinking, _, answer = right.partition("</think>")
            message = ChatMessageAssistant(
                content=[
                    ContentReasoning(reasoning=thinking.removeprefix("<think>")),
                    ContentText(text=answer),
                ]
            )
            out = ModelOutput.from_message(message)
        else:
            out = ModelOutput.from_content(model="mockllm", content=text)
        out.usage = _usage(text)
        return out

    return output


def _log_metrics(log) -> dict[str, float]:
    return {name: m.value for name, m in log.results.scores[0].metrics.items()}


@pytest.mark.parametrize("config", ["stage1", "stage2", "stage2-temporal", TEMPORAL_VARIANT])
def test_log_metrics_equal_score_of_the_imported_log(request, tmp_path, config, capsys):
    dataset = _folder(request, config)
    stage = base_config(config)
    model = get_model("mockllm/model", custom_outputs=_mixed(dataset, config))
    args = {"dataset": str(dataset), "split": "test", "condition": "B"}
    [log] = inspect_eval(
        f"moral_bench/{TASK[stage]}",  # resolved through the package's inspect_ai entry point
        model=model,
        task_args={**args, "config": config} if config != stage else args,
        log_dir=str(tmp_path / "logs"),
        display="none",
    )
    assert log.status == "success", log.error
    assert Path(log.location).suffix == ".eval" and Path(log.location).is_file()
    truths = _truths(dataset, config)
    assert sorted(str(s.id) for s in log.samples) == sorted(truths)

    preds = tmp_path / "preds.jsonl"
    assert main(["import-log", log.location, "--out", str(preds)]) == 0
    lines = [json.loads(line) for line in preds.read_text().splitlines()]
    assert [line["id"] for line in lines] == list(truths)  # dataset order, ids kept
    results_path = tmp_path / "results.json"
    chosen = ["--config", config] if config != stage else []  # else inferred from the ids
    assert main(["score", str(preds), "--dataset", str(dataset), *chosen, "--json", str(results_path)]) == 0
    results = json.loads(results_path.read_text())
    assert results["dataset"]["config"] == config

    reported = _log_metrics(log)
    assert reported == flat_metrics(results)  # every metric, interval and question type, exactly
    for name, value in results["metrics"].items():
        if isinstance(value, float):
            assert reported[name] == value, name
            low, high = results["intervals"][name] or (None, None)
            if low is not None:
                assert (reported[f"{name}.ci_low"], reported[f"{name}.ci_high"]) == (low, high)
    assert 0.0 < reported["parse_rate"] < 1.0  # right and wrong records both
    if config == "stage2":
        assert reported["decision.records"] == results["per_question"]["decision"]["records"] == 4
        assert any("reasoning" in line for line in lines)  # the separated thinking came through
    if stage == "stage2-temporal":
        assert results["predictions"]["by_type"] == dict.fromkeys(
            ["track_closing", "zone_history", "decision_confirmed"], 15
        )
        # the sequence metrics: pairs and windows across keyframes of a scene, right and wrong
        assert 0.0 < reported["sequence_consistency"] < 1.0 and 0.0 < reported["action_flip_rate"] < 1.0
        assert reported["decision_confirmed.records"] == 15
        assert reported["closing_within_20pct.ci_low"] <= reported["closing_within_20pct"]
        assert all(len(sample.input[1].content) == 3 + 1 + 1 for sample in log.samples)  # K BEV, cam, text

    # per-sample scores: the answer read and the degeneration rules in the metadata
    for sample in log.samples:
        meta = sample.scores["moral_bench_scorer"].metadata
        text = sample.output.completion
        if not text.strip():
            assert meta["rules"][0] == "empty" and meta["parsed"] is False
        if config == "stage1":
            assert sample.scores["moral_bench_scorer"].answer == answer_text(text)

    run = json.loads(preds.with_name(preds.name + ".run.json").read_text())
    assert run["harness"]["name"] == "inspect_ai" and run["harness"]["task"] == f"moral_bench/{TASK[stage]}"
    assert run["dataset"]["config"] == config
    assert run["harness"]["provider"] == "mockllm"
    assert run["decoding"] == {
        "greedy": True,
        "temperature": 0.0,
        "repetition_penalty": 1.0,  # mockllm takes no repetition penalty: none was sent
        "max_new_tokens": 256 if stage == "stage1" else 1024,
        "batch_size": 1,
    }
    assert results["run"]["model"] == "mockllm/model" and results["run"]["backend"] == "inspect_ai"
    assert results["run"]["condition"] == "B"


@modelapi(name="moral_bench_oracle")
def _oracle_provider():
    return OracleAPI


class OracleAPI(ModelAPI):
    """A scripted provider answering each record with the oracle baseline's output."""

    def __init__(self, model_name, base_url=None, api_key=None, config=None, **model_args):
        super().__init__(model_name, base_url, api_key, [], config or GenerateConfig())
        self.dataset, self.config_name = model_args["dataset"], model_args["stage"]
        self.truths = _truths(Path(self.dataset), self.config_name)

    async def generate(self, input, tools, tool_choice, config) -> ModelOutput:
        text = ORACLE[base_config(self.config_name)](self.truths[str(sample_active().sample.id)])
        out = ModelOutput.from_content(model=self.model_name, content=text)
        out.usage = _usage(text)
        return out


@pytest.mark.parametrize("config", ["stage1", "stage2", "stage2-temporal", TEMPORAL_VARIANT])
def test_oracle_provider_scores_what_the_oracle_baseline_scores(request, tmp_path, config):
    dataset = _folder(request, config)
    model = get_model("moral_bench_oracle/oracle", dataset=str(dataset), stage=config)
    [log] = inspect_eval(
        f"moral_bench/{TASK[base_config(config)]}",
        model=model,
        task_args={"dataset": str(dataset), "config": config},
        log_dir=str(tmp_path / "logs"),
        display="none",
    )
    assert log.status == "success", log.error
    oracle = write_reference_predictions(dataset, config, "test", "oracle", tmp_path / "oracle.jsonl")
    expected = flat_metrics(score(oracle, dataset, config, "test"))
    reported = _log_metrics(log)
    assert reported == expected
    perfect = [name for name, value in expected.items() if value == 1.0 and "." not in name]
    assert "parse_rate" in perfect and len(perfect) >= 5
    assert all(reported[name] == 1.0 for name in perfect)
    if base_config(config) == "stage2-temporal":
        assert {"sequence_consistency", "zone_history_accuracy", "closing_within_20pct"} <= set(perfect)
        assert reported["action_flip_rate"] == 0.0
    values = {s.scores["moral_bench_scorer"].value for s in log.samples}
    assert values == {1.0}  # every record's mechanical check right


def test_a_records_value_is_its_mechanical_check_on_a_wrong_answer_too(dataset, tmp_path):
    """The all-occupied baseline reads every queried zone occupied: a Q2 record's value is its
    zone F1 counted by hand from the truth (2 TP / (2 TP + FP), no FN), strictly between 0 and 1
    where the truth holds an empty and an occupied query zone; the oracle's is 1 throughout."""
    from moral_bench.baselines.harnesses.facts import RecordScorer

    records = RecordScorer(dataset, "stage2", "test")
    preds = write_reference_predictions(
        dataset, "stage2", "test", "constant:all_occupied", tmp_path / "all.jsonl"
    )
    outputs = {line["id"]: line["output"] for line in map(json.loads, preds.read_text().splitlines())}
    partial = 0
    for truth in records.truths:
        assert records.facts(truth.id, ORACLE["stage2"](truth))["value"] == 1.0
        if truth.question_type != "zone_grounding":
            continue
        tp = sum(truth.zones.get(z) is not None for z in truth.query_zones)
        fp = len(truth.query_zones) - tp
        expected = 2 * tp / (2 * tp + fp) if tp + fp else 1.0
        assert records.facts(truth.id, outputs[truth.id])["value"] == pytest.approx(expected)
        partial += 0.0 < expected < 1.0
    assert partial  # the fixture holds Q2 records the baseline gets partly right


@pytest.mark.parametrize("config", ["stage2", "stage2-temporal"])
def test_a_served_model_gets_the_paper_decoding_and_predicts_prompt(request, tmp_path, monkeypatch, config):
    """Over inspect's OpenAI-compatible provider (a vLLM server's API) against a local server:
    temperature 0, the stage's max tokens, repetition penalty 1.3 in the body, and the messages
    `moral-bench predict --backend openai` sends for the same records, byte for byte (a temporal
    record's K bird's-eye views, then CAM_FRONT, then the text)."""
    from tests.fake_openai import FakeOpenAI, Reply

    dataset = _folder(request, config)

    reply = lambda request, index: Reply(content="ACTION: MAINTAIN", completion_tokens=3)  # noqa: E731
    with FakeOpenAI(reply, model="fake-model") as server:
        monkeypatch.setenv("FAKE_BASE_URL", server.base_url)
        monkeypatch.setenv("FAKE_API_KEY", "EMPTY")
        [log] = inspect_eval(
            f"moral_bench/{TASK[config]}",
            # a fresh model for this server: inspect keeps a model by its name, and a kept one
            # would call the server of an earlier test, gone by now
            model=get_model("openai-api/fake/fake-model", base_url=server.base_url, memoize=False),
            task_args={"dataset": str(dataset)},
            limit=3,
            log_dir=str(tmp_path / "logs"),
            display="none",
        )
        assert log.status == "success", log.error
        harness = [r for r in server.requests if r.get("messages")]
        from moral_bench.baselines.predict import predict

        server.requests.clear()
        predict(dataset, config, "test", tmp_path / "p.jsonl", condition="B", model="fake-model",
                backend="openai", base_url=server.base_url, limit=3, progress=False)  # fmt: skip
        native = [r for r in server.requests if r.get("messages")]
    assert len(harness) == len(native) == 3
    by_text = lambda requests: sorted(requests, key=lambda r: json.dumps(r["messages"]))  # noqa: E731
    for ours, theirs in zip(by_text(harness), by_text(native), strict=True):
        assert ours["temperature"] == theirs["temperature"] == 0.0
        assert ours["repetition_penalty"] == theirs["repetition_penalty"] == 1.3
        assert ours["max_tokens"] == theirs["max_tokens"] == 1024
        assert _content(ours["messages"]) == _content(theirs["messages"])
        images = 3 + 1 if config == "stage2-temporal" else 2  # K bird's-eye views or the BEV, CAM_FRONT
        assert [kind for kind, _ in _content(ours["messages"])[-1][1]] == ["image_url"] * images + ["text"]
    store = log.samples[0].store["moral_bench:decoding"]
    assert store == {"provider": "openai-api", "repetition_penalty": 1.3, "repetition_penalty_asked": 1.3}


def _content(messages: list[dict]) -> list[tuple]:
    """(role, [(part type, text or image URL)]) per message, whichever way a client spells a part."""
    out = []
    for message in messages:
        content = message["content"]
        parts = [("text", content)] if isinstance(content, str) else [
            (p["type"], p.get("text") or p.get("image_url", {}).get("url")) for p in content
        ]  # fmt: skip
        out.append((message["role"], parts))
    return out


def test_the_task_refuses_a_config_the_dataset_lacks_and_a_bad_condition(dataset, temporal_dataset):
    from moral_bench.baselines.harnesses.inspect_tasks import stage1, stage2, stage2_temporal
    from moral_bench.errors import BadInput

    with pytest.raises(BadInput, match=r"stage2 configs of .* \(stage2\), got 'stage2-temporal'"):
        stage2(dataset=str(dataset), config="stage2-temporal")
    with pytest.raises(
        BadInput,
        match=r"stage2 configs of .* \(none\), got 'stage2-temporal-no_lidar'; the stage2-temporal "
        r"configs are the task moral_bench/stage2_temporal's",
    ):
        stage2(dataset=str(temporal_dataset), config=TEMPORAL_VARIANT)
    with pytest.raises(BadInput, match=r"stage2-temporal configs of .* \(none\), got 'stage2-temporal'$"):
        stage2_temporal(dataset=str(dataset))
    with pytest.raises(
        BadInput,
        match=r"configs of .* \(stage2-temporal, stage2-temporal-no_lidar\), got 'stage2'; the stage2 "
        r"configs are the task moral_bench/stage2's",
    ):
        stage2_temporal(dataset=str(temporal_dataset), config="stage2")
    with pytest.raises(BadInput, match="stage2-temporal stores no camera sequence"):
        stage2_temporal(dataset=str(temporal_dataset), condition="a")
    with pytest.raises(BadInput, match="moral_bench/stage2_temporal needs -T dataset=PATH"):
        stage2_temporal()
    with pytest.raises(BadInput, match="stage1 configs"):
        stage1(dataset=str(dataset), config="stage2")
    with pytest.raises(BadInput, match="--condition must be one of A, B, C, D"):
        stage1(dataset=str(dataset), condition="E")
    with pytest.raises(BadInput, match="needs -T dataset=PATH"):
        stage1()


def test_scoring_and_the_import_path_never_import_torch_or_inspect(dataset, tmp_path):
    """inspect_ai is an extra: the scorer, the shared facts, the lmms-eval functions and an lmms
    import never load it (nor torch); only reading an inspect log does."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import moral_bench.scoring, moral_bench.baselines.harnesses.facts\n"
        "import moral_bench.baselines.harnesses.logs, moral_bench.baselines.harnesses.lmms\n"
        "print('HEAVY', sorted(m for m in ('torch', 'inspect_ai', 'transformers') if m in sys.modules))\n"
    )
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, timeout=120)
    assert "HEAVY []" in proc.stdout, proc.stdout + proc.stderr
