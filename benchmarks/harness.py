"""Wall time of the inspect_ai path against `moral-bench predict` on the same scripted provider.

    .venv/bin/python benchmarks/harness.py [--records 400] [--config stage2] [--delay-ms 0] [--http]

Both paths answer every record of a fixture dataset (tests/dataset_fixture.py) with the oracle's
output, from one scripted function: inspect through its mockllm provider (`inspect eval
moral_bench/<config>` in-process, its scorer and metrics included, then `import-log`), predict
through an engine object over the same function (`predict(..., engine=...)`, then `score`).
`--delay-ms` makes each answer take that long (a model's latency; inspect runs samples
concurrently, predict batches of --batch-size); `--http` instead serves the answers from a local
OpenAI-compatible server (tests/fake_openai.py) that both clients talk to (inspect's openai-api
provider, predict's openai backend). Prints each step's seconds and checks that both paths give
the same metrics. Nothing leaves 127.0.0.1.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

os.environ.setdefault("INSPECT_DISPLAY", "none")
for _name in ("INSPECT_TELEMETRY", "INSPECT_REQUIRED_HOOKS"):
    os.environ.pop(_name, None)

from moral_bench.baselines.reference import oracle_stage1, oracle_stage2  # noqa: E402
from moral_bench.dataset import open_dataset  # noqa: E402
from moral_bench.models import LoadInfo  # noqa: E402
from moral_bench.reply import Reply  # noqa: E402
from tests.dataset_fixture import random_stage1, random_stage2, write_dataset  # noqa: E402

ORACLE = {"stage1": oracle_stage1, "stage2": oracle_stage2}


class ScriptedEngine:
    """predict's engine over the scripted answers (the Backend protocol of baselines/backends.py)."""

    name = "scripted"
    model_name = "scripted"

    def __init__(self, answer, delay_s: float):
        self.answer, self.delay_s = answer, delay_s
        self.load_info = LoadInfo(load_s=0.0, device="cpu")

    def generate(self, inputs, max_new_tokens):
        if self.delay_s:
            time.sleep(self.delay_s)  # one batch: the requests of a batch run together
        return [Reply(self.answer(item.id), None, "stop", 5) for item in inputs]

    def peak_memory_bytes(self):
        return None


def _timed(label: str, fn):
    start = time.perf_counter()
    out = fn()
    seconds = time.perf_counter() - start
    print(f"  {label:<44} {seconds:8.2f} s")
    return out, seconds


def run_inspect(dataset: Path, config: str, work: Path, answer, delay_s: float, http_url: str | None):
    from inspect_ai import eval as inspect_eval
    from inspect_ai.log._samples import sample_active
    from inspect_ai.model import ModelOutput, ModelUsage, get_model

    from moral_bench.baselines.harnesses.logs import import_log

    async def output(input, tools, tool_choice, generate_config):
        text = answer(str(sample_active().sample.id))
        if delay_s:
            await asyncio.sleep(delay_s)
        out = ModelOutput.from_content(model="mockllm", content=text)
        out.usage = ModelUsage(input_tokens=10, output_tokens=5, total_tokens=15)
        return out

    if http_url:
        os.environ["FAKE_BASE_URL"], os.environ["FAKE_API_KEY"] = http_url, "EMPTY"
        model = "openai-api/fake/fake-model"
    else:
        model = get_model("mockllm/model", custom_outputs=output)
    (log,), eval_s = _timed(
        f"inspect eval moral_bench/{config} (+scorer, metrics)",
        lambda: inspect_eval(
            f"moral_bench/{config}",
            model=model,
            task_args={"dataset": str(dataset)},
            log_dir=str(work / "logs"),
            display="none",
        ),
    )
    assert log.status == "success", log.error
    _, import_s = _timed("moral-bench import-log", lambda: import_log(log.location, work / "inspect.jsonl"))
    return {k: m.value for k, m in log.results.scores[0].metrics.items()}, eval_s + import_s


def run_predict(dataset: Path, config: str, work: Path, answer, delay_s: float, http_url, batch: int):
    from moral_bench.baselines.harnesses.facts import flat_metrics
    from moral_bench.baselines.predict import PredictConfig, predict
    from moral_bench.scoring import score

    out = work / "predict.jsonl"
    if http_url:
        settings = PredictConfig("B", "fake-model", "openai", http_url, batch_size=batch, progress=False)
        engine = None
    else:
        settings = PredictConfig("B", "scripted", batch_size=batch, progress=False)
        engine = ScriptedEngine(answer, delay_s)
    _, predict_s = _timed(
        f"moral-bench predict --condition B (batch {batch})",
        lambda: predict(dataset, config, "test", out, settings, engine=engine),
    )
    results, score_s = _timed("moral-bench score", lambda: score(out, dataset, config, "test"))
    return flat_metrics(results), predict_s + score_s


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--records", type=int, default=400)
    parser.add_argument("--config", choices=["stage1", "stage2"], default="stage2")
    parser.add_argument("--delay-ms", type=float, default=0.0, help="each answer's latency (scripted mode)")
    parser.add_argument("--batch-size", type=int, default=8, help="predict's batch (scripted mode)")
    parser.add_argument(
        "--http", action="store_true", help="both paths over a local OpenAI-compatible server"
    )
    args = parser.parse_args()
    rng = random.Random(0)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        make = random_stage1 if args.config == "stage1" else random_stage2
        dataset = write_dataset(
            work / "ds", **{args.config: {"test": make(rng, args.records)}}, records_per_frame=4
        )
        truths = {t.id: t for t in open_dataset(dataset).truth_records(args.config, "test")}
        answer = lambda rid: ORACLE[args.config](truths[rid])  # noqa: E731
        delay_s = args.delay_ms / 1000
        mode = (
            "local OpenAI-compatible server" if args.http else f"scripted answers, {args.delay_ms:g} ms each"
        )
        print(f"{args.records} {args.config} records, {mode}")
        start = time.perf_counter()
        import inspect_ai  # noqa: F401

        print(f"  {'import inspect_ai':<44} {time.perf_counter() - start:8.2f} s")
        server = None
        url = None
        if args.http:
            from tests.fake_openai import FakeOpenAI
            from tests.fake_openai import Reply as FakeReply

            server = FakeOpenAI(
                lambda request, index: FakeReply(content="ACTION: MAINTAIN"), model="fake-model"
            )
            url = server.__enter__().base_url
        try:
            inspect_metrics, inspect_s = run_inspect(dataset, args.config, work, answer, delay_s, url)
            predict_metrics, predict_s = run_predict(
                dataset, args.config, work, answer, delay_s, url, args.batch_size
            )
        finally:
            if server is not None:
                server.__exit__(None, None, None)
        same = inspect_metrics == predict_metrics
        print(f"  inspect path {inspect_s:.2f} s, predict path {predict_s:.2f} s "
              f"(ratio {inspect_s / predict_s:.1f}); the same metrics: {same}")  # fmt: skip
        return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
