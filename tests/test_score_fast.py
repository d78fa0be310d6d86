"""The scorer's fast paths (which make 100k + 100k records score in seconds) read exactly what the paths they short-cut read.

Each fast path is pinned against the general one it skips: msgspec predictions lines against
the strict json decoder and field checks, the str.find tag scan against the tag regex, the
zone-line reading against zone_lines, and a whole scoring run with every predictions line
sent the strict way against the normal run (results equal to the last decimal).
"""

import json
import os
import random
import sys

import pytest

from moral_bench import parsing, predictions, scoring, tags
from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.cli import main
from moral_bench.errors import BadInput, PredictionsError
from moral_bench.parsing import NOT_READ, TAG_ORDER, ScanReading, parse_scan, tag_sequence, zone_lines
from moral_bench.predictions import (
    ValidationReport,
    _check_object,
    _decode_line,
    _fast_line,
    read_predictions,
)
from moral_bench.scoring import score
from tests.dataset_fixture import random_stage1, random_stage2, write_dataset

TAGS = "<think>[CONDITIONS] c [OBSERVE_BEV] o [PHYSICS_WORK] p [SECOND_CHECK] s [UNCERTAINTY] u</think>"
LINES: list[bytes] = [
    b'{"id": "a", "output": "x"}',
    b'{"id": "a", "output": "x", "reasoning": null, "meta": null}',
    b'{"id": "a", "output": "x", "reasoning": "r", "meta": {"condition": "oracle", "n": [1, 2.5, true]}}',
    b' {"id":"a","output":""} ',
    '{"id": "a", "output": "caf\u00e9 \u00fcber"}'.encode(),
    b'{"id": "a", "output": "\\u00e9"}',  # an escape: strict path
    b'{"id": "a", "output": "\\ud800"}',  # a lone surrogate: a problem
    b'{"id": "a", "id": "b", "output": "x"}',  # a repeated field
    b'{"id": "a", "output": "x", "meta": {"k": 1, "k": 2}}',
    b'{"id": "a", "output": "x", "meta": {"k": NaN}}',
    b'{"id": "a", "output": "x", "meta": {"k": 1e400}}',
    b'{"id": "a", "output": "x", "meta": {"k": 123456789012345678901234567890}}',
    b'\xef\xbb\xbf{"id": "a", "output": "x"}',
    b'{"id": "a", "output": "\xff"}',
    b'{"id": "a", "output": "a\tb"}',
    b'{"id": "a", "output": "x"} trailing',
    b'{"id": "", "output": "x"}',
    b'{"id": 1, "output": "x"}',
    b'{"output": "x"}',
    b'{"id": "a"}',
    b'{"id": "a", "output": 3}',
    b'{"id": "a", "output": "x", "reasoning": 3}',
    b'{"id": "a", "output": "x", "meta": []}',
    b'{"id": "a", "output": "x", "extra": 1}',
    b'["id", "output"]',
    b"",
    b"   ",
    b'{"id": "a", "output": "x", "meta": {"k": ' + b"[" * 300 + b"]" * 300 + b"}}",
    b'{"id": "a", "output": "x", "meta": {"k": ' + b"[" * 5000 + b"]" * 5000 + b"}}",
]


def _strict(raw: bytes):
    """(id, output, reasoning, meta) as the strict path reads a line, or None when it refuses it."""
    obj, problem = _decode_line(raw)
    if problem is not None:
        return None
    rid, problems = _check_object(obj, b"\\u" in raw)
    if problems:
        return None
    return rid, obj["output"], obj.get("reasoning"), obj.get("meta")


@pytest.mark.parametrize("raw", LINES)
def test_a_fast_line_reads_as_the_strict_path_does(raw):
    fast = _fast_line(raw)
    if fast is not None:
        assert (fast.id, fast.output, fast.reasoning, fast.meta) == _strict(raw)


def test_the_fast_path_takes_the_ordinary_lines_only():
    fast = [k for k, raw in enumerate(LINES) if _fast_line(raw) is not None]
    strict = [k for k, raw in enumerate(LINES) if _strict(raw) is not None]
    # the plain lines, a repeated meta key (the last wins in both) and a big integer go fast; the
    # escape, 1e400 (inf, which msgspec refuses) and the 300-deep meta go the strict way
    assert fast == [0, 1, 2, 3, 4, 8, 11]
    assert strict == [0, 1, 2, 3, 4, 5, 8, 10, 11, 27]


def test_read_predictions_reports_the_same_with_and_without_the_fast_path(tmp_path, monkeypatch):
    lines = [*LINES, b'{"id": "a", "output": "again"}', b'{"id": "zz", "output": "unknown"}']
    path = tmp_path / "p.jsonl"
    path.write_bytes(
        b"\n".join(line.replace(b'"a"', f'"r{k}"'.encode()) for k, line in enumerate(lines)) + b"\n"
    )
    expected = dict.fromkeys([f"r{k}" for k in range(len(lines))] + ["r99"])

    def run():
        report = ValidationReport(path)
        got = list(read_predictions(path, expected, report))
        return got, report

    fast, fast_report = run()
    monkeypatch.setattr(predictions, "_fast_line", lambda raw: None)
    strict, strict_report = run()
    assert fast == strict
    assert [p.line - 1 for p in fast] == [0, 1, 2, 3, 4, 5, 8, 10, 11, 27, 29]  # 29: "again", a new id
    assert vars(fast_report) == vars(strict_report)
    assert fast_report.missing[-1] == "r99" and fast_report.problem_count == 20  # 31 lines - 11 valid


def _regex_tags(text: str) -> list[str]:
    return [tags._spelling(g) for g in tags._ANY_TAG.findall(text)]


def test_the_tag_scan_equals_the_regex_scan():
    rng = random.Random(3)
    pieces = [
        *TAG_ORDER,
        "<THINK>",
        "< /answer >",
        "[ conditions ]",
        "<",
        "[",
        "x",
        "\n",
        "[CONDITIONS",
        "</think",
    ]
    texts = [TAGS + "<answer>ok</answer>", TAGS + "<answer>a < b</answer>", "", "plain"]
    texts += ["".join(rng.choice(pieces) for _ in range(rng.randrange(1, 14))) for _ in range(3000)]
    texts += ["".join(rng.sample(TAG_ORDER, len(TAG_ORDER))) for _ in range(300)]  # 9 openers, any order
    for text in texts:
        assert tag_sequence(text) == _regex_tags(text), text
    assert tag_sequence(TAGS + "<answer>ok</answer>") == list(TAG_ORDER)


def _zone_lines_scan(text: str) -> ScanReading:
    """parse_scan as it was: through zone_lines."""
    zones, invalid = {}, set()
    for zone, _, value in zone_lines(text):
        if value is NOT_READ:
            invalid.add(zone)
        else:
            zones[zone] = value
    return ScanReading(zones, frozenset(invalid))


def test_the_zone_reading_equals_zone_lines():
    rng = random.Random(4)
    values = ["empty", "Empty", " empty.", "car | 10-20m | 12.5m | approaching", "CAR|10-20 m|12.5 metres|Approaching",
              "car | 10-20m | -1m | approaching", "truck | 0-5m | 3.0m | static", "nonsense", ""]  # fmt: skip
    zones = ["F", "fl", "Zone RR", "- **B**", "1. L", "X"]
    for _ in range(2000):
        text = "\n".join(f"{rng.choice(zones)}: {rng.choice(values)}" for _ in range(rng.randrange(0, 10)))
        assert parse_scan(text) == _zone_lines_scan(text), text


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    rng = random.Random(11)
    root = write_dataset(
        tmp_path_factory.mktemp("ds"),
        stage1={"test": random_stage1(rng, 60)},
        stage2={"test": random_stage2(rng, 80)},
        shard_rows=25,
    )
    out = tmp_path_factory.mktemp("preds")
    runs = {}
    for config in ("stage1", "stage2"):
        for kind in ("oracle", "blind"):
            runs[(config, kind)] = write_reference_predictions(
                root, config, "test", kind, out / f"{config}.{kind}.jsonl"
            )
        # and outputs of every shape: tags and answers shuffled, cased, cut, repeated
        oracle = [json.loads(line) for line in runs[(config, "oracle")].read_text().splitlines()]
        mixed = out / f"{config}.mixed.jsonl"
        with mixed.open("w") as handle:
            for k, row in enumerate(oracle):
                text = row["output"]
                text = [text, text.upper(), text[: len(text) // 2], text.replace("<", "< "), text * 5, ""][
                    k % 6
                ]
                handle.write(json.dumps({"id": row["id"], "output": text, "reasoning": "[CONDITIONS] r" if k % 4 else None},
                                        ensure_ascii=k % 3 == 0) + "\n")  # fmt: skip
        runs[(config, "mixed")] = mixed
    return root, runs


@pytest.mark.parametrize("kind", ["oracle", "blind", "mixed"])
@pytest.mark.parametrize("config", ["stage1", "stage2"])
def test_results_equal_with_every_line_read_the_strict_way(built, monkeypatch, config, kind):
    root, runs = built
    fast = score(runs[(config, kind)], root, bootstrap_samples=200)
    monkeypatch.setattr(predictions, "_fast_line", lambda raw: None)
    strict = score(runs[(config, kind)], root, bootstrap_samples=200)
    for doc in (fast, strict):
        doc["provenance"].pop("created")
    assert json.dumps(fast, sort_keys=True) == json.dumps(strict, sort_keys=True)


def test_the_last_readable_key_line_equals_key_lines():
    rng = random.Random(5)
    lines = ["ACTION: BRAKE", "action: emergency brake", "ACTION: stop", "closer: F", "Closer: fl, the car", "closer: X",
             "RANKING: F > L", "ranking: none", "RANKING: F > F", "CLOSING_SPEED: 3.5 m/s", "closing speed: fast",
             "TTC: inf", "TTC: -1 s", "ttc: 2.5 s", "- **ACTION**: MAINTAIN", "prose"]  # fmt: skip
    for _ in range(2000):
        text = "\n".join(rng.choice(lines) for _ in range(rng.randrange(0, 8)))
        for key in ("action", "closer", "ranking", "closing_speed", "ttc"):
            readable = [line.value for line in parsing.key_lines(text, key) if line.value is not None]
            assert parsing._last_read(text, key) == (readable[-1] if readable else None), (key, text)


@pytest.mark.parametrize("kind", ["oracle", "blind", "mixed"])
@pytest.mark.parametrize("config", ["stage1", "stage2"])
def test_results_equal_with_worker_processes(built, monkeypatch, config, kind):
    """Outputs compared by forked workers, in batches of 7 (many batches, the queue full), give
    the one-process results to the last decimal, distinct-output groups included."""
    root, runs = built
    alone = score(runs[(config, kind)], root, bootstrap_samples=200, workers=1)
    monkeypatch.setattr(scoring, "_BATCH", 7)
    for workers in (2, 3):
        shared = score(runs[(config, kind)], root, bootstrap_samples=200, workers=workers)
        for doc in (alone, shared):
            doc["provenance"].pop("created", None)
        assert json.dumps(shared, sort_keys=True) == json.dumps(alone, sort_keys=True)


def test_workers_report_a_bad_file_as_one_process_does(built, tmp_path, monkeypatch):
    root, runs = built
    lines = runs[("stage2", "mixed")].read_text().splitlines()
    bad = tmp_path / "bad.jsonl"
    # a duplicate of line 1 (read by a worker's batch), an unknown id, a broken line, one dropped
    bad.write_text(
        "\n".join([*lines[:30], lines[0], '{"id": "s2-nope", "output": ""}', "{", *lines[31:]]) + "\n"
    )
    monkeypatch.setattr(scoring, "_BATCH", 5)
    messages = []
    for workers in (1, 2):
        with pytest.raises(PredictionsError) as info:
            score(bad, root, workers=workers)
        messages.append(str(info.value))
    assert messages[0] == messages[1]
    assert "line 31: duplicate id" in messages[0] and "line 32: unknown id" in messages[0]
    assert (
        "line 33: invalid JSON" in messages[0]
        and "1 of 80 ids of stage2/test have no prediction" in messages[0]
    )


def _die(batch):
    os._exit(1)  # a worker killed mid-batch (the OOM killer's SIGKILL leaves the pool the same way)


@pytest.mark.skipif(sys.platform != "linux", reason="workers fork on Linux only")
def test_a_worker_that_dies_fails_the_score_with_one_message_and_no_results(
    built, tmp_path, monkeypatch, capsys
):
    root, runs = built
    monkeypatch.setattr(scoring, "_BATCH", 5)
    monkeypatch.setattr(scoring, "_rows_task", _die)  # forked workers inherit the patch
    with pytest.raises(scoring.WorkerDied, match="ended abruptly .* --workers 1"):
        score(runs[("stage1", "mixed")], root, workers=2)
    out = tmp_path / "r.json"
    argv = ["score", str(runs[("stage1", "mixed")]), "--dataset", str(root), "--no-progress"]
    assert main([*argv, "--workers", "2", "--json", str(out)]) == 1
    err = capsys.readouterr().err
    assert "error: a scoring worker process ended abruptly" in err and "Traceback" not in err
    assert not out.exists()


def test_worker_count():
    assert scoring._workers_for(None, scoring.PARALLEL_MIN_RECORDS - 1) == 1
    assert scoring._workers_for(3, 10) == (3 if sys.platform == "linux" else 1)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    expected = min(scoring.MAX_WORKERS, cpus) if sys.platform == "linux" else 1
    assert scoring._workers_for(None, scoring.PARALLEL_MIN_RECORDS) == expected
    for bad in (0, -1, True, 1.5):
        with pytest.raises(BadInput, match="workers must be a whole number >= 1"):
            scoring._workers_for(bad, 10)


def test_score_command_takes_workers(built, tmp_path, capsys):
    root, runs = built
    outs = []
    for workers in ("1", "2"):
        out = tmp_path / f"r{workers}.json"
        argv = ["score", str(runs[("stage1", "mixed")]), "--dataset", str(root), "--no-progress"]
        assert main([*argv, "--workers", workers, "--json", str(out)]) == 0
        doc = json.loads(out.read_text())
        doc["provenance"].pop("created", None)
        outs.append(doc)
    assert outs[0] == outs[1]
    assert main(["score", str(runs[("stage1", "mixed")]), "--dataset", str(root), "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err
    assert main(["score", "--help"]) == 0
    helped = " ".join(capsys.readouterr().out.split())
    assert (
        f"{scoring.PARALLEL_MIN_RECORDS:,} records" in helped and f"at most {scoring.MAX_WORKERS}" in helped
    )
