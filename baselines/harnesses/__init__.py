"""moral-bench inside the evaluation harnesses people use (docs/harnesses.md).

`facts`: one record's facts and a run's metrics, the scorer's own (moral_bench.metrics), shared by
both harnesses; `inspect_tasks`: the inspect_ai tasks `moral_bench/stage1`, `moral_bench/stage2`
and `moral_bench/stage2_temporal` (registered through the `inspect_ai` entry point); `lmms`: the
lmms-eval task folder and the functions its utils module binds; `logs`: an inspect log or an
lmms-eval samples file back into a predictions file and its sidecar (`moral-bench import-log`).
"""
