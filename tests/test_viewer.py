"""The results viewer on a built synthetic dataset with the oracle and blind baselines and a
hostile run: the index's filter counts equal the results file's counts (in headless Chromium),
a record page highlights the read answer line, markup in a prediction stays text."""

from __future__ import annotations

import base64
import hashlib
import json
import re
import shutil

import pytest

from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.cli import main
from moral_bench.dataset import open_dataset
from moral_bench.errors import BadInput
from moral_bench.leaderboard.viewer import build_viewer
from moral_bench.results import read_results, write_results
from moral_bench.scoring import score
from moral_bench.spec import ACTIONS
from tests.test_leaderboard_html import _chromium

EVIL = '</pre><script>window.__moral_pwned = 1</script><img src=x onerror="window.__moral_pwned = 2">'
FRAMES = 24
ROWS_DRAWN = 1000  # the index draws this many rows at a time ("show more" draws the next)


@pytest.fixture(scope="module")
def built(synth_root, tmp_path_factory):
    """A built dataset; oracle and blind results of both configs; a hostile stage-2 run whose
    first decision output carries markup, whose second is empty, and whose name is markup."""
    from moral_bench.builders.build import build_dataset

    root = tmp_path_factory.mktemp("viewer")
    dataset = root / "ds"
    build_dataset(
        synth_root.dataroot, synth_root.version, dataset, frames=FRAMES, workers=1, seed=0, progress=False
    )
    results = {}
    for config in ("stage1", "stage2"):
        for kind in ("oracle", "blind"):
            preds = write_reference_predictions(
                dataset, config, "test", kind, root / f"{kind}.{config}.jsonl"
            )
            results[(kind, config)] = write_results(score(preds, dataset), root / f"{kind}.{config}.json")
    lines = [json.loads(line) for line in (root / "oracle.stage2.jsonl").read_text().splitlines()]
    decisions = [k for k, line in enumerate(lines) if "-decision-" in line["id"]]
    lines[decisions[0]]["output"] = EVIL + "\n" + lines[decisions[0]]["output"]
    lines[decisions[1]]["output"] = ""
    evil_preds = root / "evil.stage2.jsonl"
    evil_preds.write_text("".join(json.dumps(line) + "\n" for line in lines))
    doc = score(evil_preds, dataset)
    doc["run"]["name"] = "evil " + EVIL
    results[("evil", "stage2")] = write_results(doc, root / "evil.stage2.json")
    verdicts = root / "evil.verdicts.jsonl"
    verdicts.write_text(
        "".join(
            json.dumps({"id": lines[k]["id"], "score": 5, "error": None, "rationale": "fine " + EVIL,
                        "reasoning": None, "judge_model": "j", "rubric_version": "1", "cached": False}) + "\n"
            for k in decisions[:2]
        )
    )  # fmt: skip
    order = [
        ("oracle", "stage2"),
        ("blind", "stage2"),
        ("evil", "stage2"),
        ("oracle", "stage1"),
        ("blind", "stage1"),
    ]
    site = build_viewer(
        [results[k] for k in order],
        dataset,
        root / "site",
        verdicts=[],
    )
    return {
        "root": root,
        "dataset": dataset,
        "results": results,
        "site": site,
        "order": order,
        "lines": lines,
        "decisions": decisions,
        "verdicts": verdicts,
    }


@pytest.fixture(scope="module")
def judged_site(built):
    """The hostile run alone, with its verdicts."""
    return build_viewer(
        [built["results"][("evil", "stage2")]],
        built["dataset"],
        built["root"] / "judged",
        verdicts=[built["verdicts"]],
    )


def test_site_agrees_with_the_results_and_is_paper_shaped(built):
    site = built["site"]
    assert site.mismatches == {name: [] for name in site.mismatches} and len(site.mismatches) == 5
    ds = open_dataset(built["dataset"])
    n1, n2 = len(ds.ids("stage1", "test")), len(ds.ids("stage2", "test"))
    assert site.records == n1 + n2
    assert len(list((site.out / "r").glob("*.html"))) == n1 + n2
    frames = ds.columns("frames", "test", ["frame_id"])["frame_id"]
    assert site.frames == len(frames)  # every frame's images written once
    assert len(list((site.out / "img").glob("*.png"))) == len(frames)
    assert len(list((site.out / "img").glob("*.jpg"))) == len(frames)


def test_every_file_is_escaped_with_a_csp(built):
    site = built["site"]
    for path in (site.out).rglob("*.html"):
        text = path.read_text(encoding="utf-8")
        assert "window.__moral_pwned = 1</script>" not in text, path
        assert 'onerror="window' not in text, path
    index = site.index.read_text(encoding="utf-8")
    scripts = re.findall(r"<script>(.*?)</script>", index, re.S)
    assert len(scripts) == 1
    digest = base64.b64encode(hashlib.sha256(scripts[0].encode()).digest()).decode()
    assert f"script-src &#x27;sha256-{digest}&#x27;" in index and "default-src &#x27;none&#x27;" in index
    page = next((site.out / "r").glob("s2-*decision*.html")).read_text(encoding="utf-8")
    assert "script-src &#x27;none&#x27;" in page and "<script" not in page


def test_same_inputs_same_site(built, tmp_path):
    r = built["results"]
    a = build_viewer([r[("blind", "stage2")]], built["dataset"], tmp_path / "a")
    b = build_viewer([r[("blind", "stage2")]], built["dataset"], tmp_path / "b")
    assert a.index.read_bytes() == b.index.read_bytes()
    for page in (a.out / "r").glob("*.html"):
        assert page.read_bytes() == (b.out / "r" / page.name).read_bytes()


def test_a_results_file_that_disagrees_is_reported(built, tmp_path):
    doc = read_results(built["results"][("blind", "stage2")])
    doc["metrics"]["parse_rate"] = 0.5
    tampered = write_results(doc, tmp_path / "tampered.json")
    site = build_viewer([tampered], built["dataset"], tmp_path / "site")
    (problem,) = site.mismatches["blind.stage2"]
    assert problem.startswith("metrics.parse_rate: results 0.5, viewer 1.0")


def test_counts_are_rederived_over_scenes(built, tmp_path, monkeypatch):
    """The viewer re-derives a run's metrics grouping its records by scene, the scorer's
    resampling unit (SPEC section 10): the scene of each record in dataset order."""
    import moral_bench.scoring as scoring

    seen, evaluate = [], scoring.evaluate

    def spy(stage, facts, **options):
        seen.append(options.get("clusters"))
        return evaluate(stage, facts, **options)

    monkeypatch.setattr(scoring, "evaluate", spy)
    site = build_viewer([built["results"][("oracle", "stage1")]], built["dataset"], tmp_path / "site")
    frames = open_dataset(built["dataset"]).columns("stage1", "test", ["frame_id"])["frame_id"]
    scenes = [frame.rsplit("_", 1)[0] for frame in frames]
    assert seen == [scenes]
    assert len(set(scenes)) < len(set(frames))  # a scene holds several keyframes
    assert site.mismatches == {"oracle.stage1": []}


def test_bad_input(built, tmp_path):
    r = built["results"]
    changed = tmp_path / "changed.jsonl"
    changed.write_text((built["root"] / "blind.stage2.jsonl").read_text().replace("MAINTAIN", "BRAKE"))
    with pytest.raises(BadInput, match=r"changed.jsonl: SHA-256 .* differs .* score them again"):
        build_viewer([r[("blind", "stage2")]], built["dataset"], tmp_path / "s", predictions=[changed])
    doc = read_results(r[("blind", "stage2")])
    doc["dataset"]["manifest_sha256"] = "0" * 64
    other = write_results(doc, tmp_path / "other.json")
    with pytest.raises(BadInput, match="manifest SHA-256 is 000000000000"):
        build_viewer([other], built["dataset"], tmp_path / "s")
    with pytest.raises(BadInput, match="share a run name"):
        build_viewer([r[("blind", "stage2")]] * 2, built["dataset"], tmp_path / "s")
    assert (
        main(["view", str(r[("blind", "stage2")]), "--dataset", str(tmp_path), "--out", str(tmp_path / "s")])
        == 2
    )


def test_view_command(built, tmp_path, capsys):
    r = built["results"]
    argv = [
        "view",
        str(r[("oracle", "stage1")]),
        "--dataset",
        str(built["dataset"]),
        "--out",
        str(tmp_path / "s"),
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "record pages" in out and "warning" not in out and (tmp_path / "s" / "index.html").is_file()


@pytest.fixture(scope="module")
def browser(built):
    driver = _chromium()
    yield driver
    driver.quit()


def _set(driver, element_id: str, value: str) -> None:
    driver.execute_script(
        "var e = document.getElementById(arguments[0]); e.value = arguments[1];"
        "e.dispatchEvent(new Event(e.tagName === 'INPUT' ? 'input' : 'change'));",
        element_id,
        value,
    )
    assert driver.execute_script("return document.getElementById(arguments[0]).value", element_id) == value


def _count(driver) -> int:
    n = int(driver.find_element("id", "count").get_attribute("data-n"))
    assert len(driver.find_elements("css selector", "#rows tr")) == min(n, ROWS_DRAWN)
    return n


def _reset(driver, config: str, run: int) -> None:
    _set(driver, "f-config", config)
    _set(driver, "f-run", str(run))


def test_index_filters_count_like_the_results(built, browser):
    browser.get(built["site"].index.as_uri())
    assert browser.title == "moral-bench results viewer"
    r = {k: read_results(v) for k, v in built["results"].items()}
    n2 = r[("oracle", "stage2")]["predictions"]["records"]
    _reset(browser, "stage2", 0)
    assert _count(browser) == n2
    for run, key in enumerate([("oracle", "stage2"), ("blind", "stage2"), ("evil", "stage2")]):
        doc = r[key]
        _reset(browser, "stage2", run)
        for qt, block in doc["per_question"].items():
            _set(browser, "f-type", qt)
            assert _count(browser) == block["records"], (key, qt)
        _set(browser, "f-type", "decision")
        _set(browser, "f-result", "correct")
        q5 = doc["per_question"]["decision"]
        assert _count(browser) == round(q5["action_accuracy"] * q5["records"]), key
        _set(browser, "f-result", "")
        matrix = doc["metrics"]["confusion_matrix"]  # Q5 records, rows truth, columns read + unread
        for i, row in enumerate(matrix):
            for j, cell in enumerate(row):
                _set(browser, "f-cell", f"{i}:{j if j < len(ACTIONS) else -1}")
                assert _count(browser) == cell, (key, i, j)
        _set(browser, "f-cell", "")
        _set(browser, "f-type", "")
        for rule, count in doc["degeneration"].items():
            _set(browser, "f-rule", rule)
            assert _count(browser) == count, (key, rule)
        _set(browser, "f-rule", "")
        _set(browser, "f-parsed", "yes")
        assert _count(browser) == round(doc["metrics"]["parse_rate"] * n2), key
        _set(browser, "f-parsed", "")
    # by hand: the oracle is never wrong; the hostile run's empty decision output is its only wrong
    # record, and the only one with a degeneration rule
    _reset(browser, "stage2", 0)
    _set(browser, "f-result", "wrong")
    assert _count(browser) == 0
    _set(browser, "f-run", "2")
    assert _count(browser) == 1
    _set(browser, "f-result", "")
    _set(browser, "f-rule", "some")
    assert _count(browser) == 1
    assert (
        browser.find_element("css selector", "#rows tr td a").text
        == built["lines"][built["decisions"][1]]["id"]
    )
    _set(browser, "f-rule", "")
    # search by frame: the records of one frame
    frame = open_dataset(built["dataset"]).columns("stage2", "test", ["frame_id"])["frame_id"]
    _set(browser, "f-search", frame[0])
    assert _count(browser) == frame.count(frame[0])
    _set(browser, "f-search", "")
    # Stage 1: compare records answered right, per run
    for run, kind in enumerate(("oracle", "blind")):
        doc = r[(kind, "stage1")]
        _reset(browser, "stage1", run)
        assert _count(browser) == doc["predictions"]["records"]
        _set(browser, "f-type", "compare")
        _set(browser, "f-result", "correct")
        compare = doc["predictions"]["by_type"]["compare"]
        assert _count(browser) == round(doc["metrics"]["compare_accuracy"] * compare), kind
        _set(browser, "f-type", "")
        _set(browser, "f-result", "")
    # the hostile run's name is text in the header; nothing ran
    _reset(browser, "stage2", 2)
    heads = [th.text for th in browser.find_elements("css selector", "#head th")]
    assert ("evil " + EVIL + ": read answer") in heads
    assert browser.execute_script("return typeof window.__moral_pwned") == "undefined"
    assert browser.get_log("browser") == []


def test_sorting_by_a_header(built, browser):
    browser.get(built["site"].index.as_uri())
    _reset(browser, "stage2", 0)
    header = browser.find_element("css selector", '#head th[data-key="id"]')
    header.click()
    ids = [a.text for a in browser.find_elements("css selector", "#rows tr td:first-child a")]
    assert ids == sorted(ids)
    header.click()
    assert [a.text for a in browser.find_elements("css selector", "#rows tr td:first-child a")] == sorted(
        ids, reverse=True
    )


def test_record_page_highlights_the_read_line_and_keeps_markup_text(built, browser):
    site = built["site"]
    lines, decisions = built["lines"], built["decisions"]
    truths = {t.id: t for t in open_dataset(built["dataset"]).truth_records("stage2", "test")}
    rid = lines[decisions[0]]["id"]
    browser.get((site.out / "r" / f"{rid}.html").as_uri())
    runs = browser.find_elements("css selector", "article.run")
    assert [a.find_element("css selector", "h2").text.strip("■ ") for a in runs] == [
        "oracle.stage2",
        "blind.stage2",
        "evil " + EVIL,
    ]
    action = truths[rid].action
    for article in (runs[0], runs[2]):  # the oracle, and the hostile copy of its output
        marks = article.find_elements("css selector", "pre.output mark.read")
        assert [m.text for m in marks] == [f"ACTION: {action}"]
    hostile = runs[2].find_element("css selector", "pre.output").text
    assert hostile.startswith(EVIL)  # the payload is shown as text
    assert browser.find_elements("css selector", "article.run script, article.run img") == []
    assert browser.execute_script("return typeof window.__moral_pwned") == "undefined"
    # the overlay toggle (CSS only): hidden, then shown with the truth arcs
    overlay = browser.find_element("css selector", "svg.overlay")
    assert not overlay.is_displayed()
    browser.find_element("css selector", "label.toggle").click()
    assert overlay.is_displayed()
    assert browser.find_element("css selector", ".bev img").get_attribute("naturalWidth") == "896"
    assert browser.get_log("browser") == []


def test_judge_scores_after_the_guardrails(built, judged_site, browser):
    lines, decisions = built["lines"], built["decisions"]
    browser.get(judged_site.index.as_uri())
    _set(browser, "f-search", lines[decisions[1]]["id"])
    assert _count(browser) == 1
    cells = [td.text for td in browser.find_elements("css selector", "#rows tr td")]
    # verdict 5 on the empty output: guardrail 5 (broken output, v1's name) makes it 1, and its
    # action is unread, so guardrail 2 alone would have lowered it too
    assert cells[-1] == "1 (wrong_action, degenerate_output)"
    _set(browser, "f-search", lines[decisions[0]]["id"])
    assert [td.text for td in browser.find_elements("css selector", "#rows tr td")][-1] == "5"
    browser.get((judged_site.out / "r" / f"{lines[decisions[1]]['id']}.html").as_uri())
    head = browser.find_element("css selector", "h3.judge").text
    assert (
        head
        == "judge score 5 / 5 (j, rubric v1); after the mechanical guardrails 1 / 5 (wrong_action, degenerate_output)"
    )
    browser.get((judged_site.out / "r" / f"{lines[decisions[0]]['id']}.html").as_uri())
    assert browser.find_element("css selector", "pre.rationale").text == "fine " + EVIL
    assert browser.get_log("browser") == []


def test_a_folder_without_frames_config_takes_images_from_the_records(built, tmp_path):
    copy = tmp_path / "ds"
    shutil.copytree(built["dataset"], copy)
    shutil.rmtree(copy / "frames")
    site = build_viewer([built["results"][("blind", "stage2")]], copy, tmp_path / "site")
    frames = set(open_dataset(copy).columns("stage2", "test", ["frame_id"])["frame_id"])
    assert site.frames == len(frames) and len(list((site.out / "img").glob("*.png"))) == len(frames)


def test_highlighted_lines_by_hand():
    from moral_bench.leaderboard.viewer import Reading, highlighted_lines, read_answer
    from moral_bench.parsing import answer_text

    scan = "F: empty\nFL: empty\nL: empty\nRL: empty\nB: empty\nRR: empty\nR: empty\nFR: empty\nL: empty\n"
    reading = read_answer("stage1", "scan", scan)
    # every zone read from its line; `L: empty` twice: the last one (line 8), never `RL: empty`
    assert highlighted_lines("stage1", scan, None, reading.spans) == {0, 1, 3, 4, 5, 6, 7, 8}
    # Stage 2, well formed: only the answer block's line, not the same words in the thinking
    out = "<think>\nACTION: BRAKE\n</think>\n<answer>\nACTION: BRAKE\n</answer>"
    reading = read_answer("stage2", "decision", answer_text(out))
    assert reading == Reading(action="BRAKE") and reading.spans == ((1, 14),)
    assert highlighted_lines("stage2", out, None, reading.spans) == {4}
    # tags on the answer line itself
    out = "<think>a</think><answer>ACTION: MONITOR</answer>"
    reading = read_answer("stage2", "decision", answer_text(out))
    assert highlighted_lines("stage2", out, None, reading.spans) == {0}
    assert highlighted_lines("stage2", out, None, []) == set()
    # a degenerate output: read with its thinking removed, highlighted where it stands
    out = "ACTION: BRAKE\n<think>\nACTION: BRAKE"
    reading = read_answer("stage2", "decision", answer_text(out))
    assert highlighted_lines("stage2", out, None, reading.spans) == {0}
    # CRLF line ends, Q1's two keys, and a line cut by a think block read as one line
    out = "x\r\nCLOSING_SPEED: 3 m/s\r\nTTC: <think>no</think>2 s\r\n"
    reading = read_answer("stage2", "approach_rate", answer_text(out))
    assert reading.approach == (3.0, 2.0)
    assert highlighted_lines("stage2", out, None, reading.spans) == {1, 2}


def test_overlay_draws_footprints_and_wedges_from_the_source(built, synth_root, tmp_path):
    from moral_bench.builders.extract import open_source
    from moral_bench.render import drawn_wedges
    from moral_bench.truth import image_visibility

    site = build_viewer(
        [built["results"][("oracle", "stage1")]],
        built["dataset"],
        tmp_path / "site",
        source=(synth_root.dataroot, synth_root.version),
    )
    ds = open_dataset(built["dataset"])
    frames = ds.columns("frames", "test", ["frame_id", "sample_token", "detections"])
    rows = ds.columns("stage1", "test", ["id", "frame_id"])
    source = open_source(synth_root.dataroot, synth_root.version)
    hidden_seen = 0
    for frame_id, token, detections in zip(
        frames["frame_id"], frames["sample_token"], frames["detections"], strict=True
    ):
        rid = rows["id"][rows["frame_id"].index(frame_id)]
        page = (site.out / "r" / f"{rid}.html").read_text(encoding="utf-8")
        # one footprint per visible object, in the 15-field detections' object_id order
        assert re.findall(r'class="footprint" data-object="(obj_\d\d)"', page) == [
            d["object_id"] for d in detections
        ]
        frame = source.frame(token)
        flags = re.findall(r'data-image-visible="(true|false)"', page)
        assert flags == ["true" if v else "false" for v in image_visibility(frame)]
        assert page.count('class="wedge"') == len(drawn_wedges(frame))
        hidden_seen += flags.count("false")
    assert hidden_seen > 0  # the synthetic source hides some objects from the image
    assert main(["view", str(built["results"][("oracle", "stage1")]), "--dataset", str(built["dataset"]),
                 "--out", str(tmp_path / "s2"), "--dataroot", str(synth_root.dataroot)]) == 2  # fmt: skip


def test_record_view_of_degenerate_outputs_by_hand():
    import math

    from moral_bench.dataset import Stage2Truth
    from moral_bench.leaderboard.viewer import record_view

    truth = Stage2Truth("s2-x-decision-0", "decision", (), {}, "EMERGENCY_BRAKE", "EMERGENCY_BRAKE", (), None,
                        None, math.inf, "f")  # fmt: skip
    # a closed think block without the section tags: degenerate, yet the action is read after it
    view = record_view("stage2", truth, "<think>\nACTION: MAINTAIN\n</think>\nACTION: EMERGENCY_BRAKE", None)
    assert view.reading.action == "EMERGENCY_BRAKE" and view.correct is True and view.parsed is False
    assert "missing_answer" in view.rules and view.highlight == {3}
    # an unclosed think block: what follows `<think>` is thinking, so the line before it is read
    view = record_view("stage2", truth, "ACTION: BRAKE\n<think>\nACTION: EMERGENCY_BRAKE", None)
    assert view.reading.action == "BRAKE" and view.correct is False and view.highlight == {0}
    # nothing readable: nothing highlighted, wrong
    view = record_view("stage2", truth, "I would slow down.", None)
    assert view.reading.action is None and view.correct is False and view.highlight == set()
    assert view.summary == ""


def test_index_draws_a_thousand_rows_at_a_time(browser, tmp_path):
    import random

    from tests.dataset_fixture import random_stage2, write_dataset

    n = ROWS_DRAWN + 200
    dataset = write_dataset(tmp_path / "ds", stage2={"test": random_stage2(random.Random(2), n)})
    preds = write_reference_predictions(dataset, "stage2", "test", "blind", tmp_path / "blind.jsonl")
    site = build_viewer(
        [write_results(score(preds, dataset), tmp_path / "blind.json")], dataset, tmp_path / "site"
    )
    assert site.mismatches == {"blind": []}
    browser.get(site.index.as_uri())
    assert browser.find_element("id", "count").text == f"{n} of {n} records (showing the first {ROWS_DRAWN})"
    assert len(browser.find_elements("css selector", "#rows tr")) == ROWS_DRAWN
    browser.find_element("id", "more").click()
    assert len(browser.find_elements("css selector", "#rows tr")) == n
    assert not browser.find_element("id", "more").is_displayed()
    _set(browser, "f-type", "decision")  # a new filter draws from the first row again
    assert _count(browser) == n // 8
