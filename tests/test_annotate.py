"""The rating page: the stratified sample, append-only ratings, resume after a restart (in real
headless Chromium, with the keyboard), the token check, and `calibrate` reading the ratings."""

from __future__ import annotations

import json
import random
import re
import threading
import urllib.error
import urllib.request
from collections import Counter

import pytest

from moral_bench.baselines.reference import write_reference_predictions
from moral_bench.cli import main
from moral_bench.errors import BadInput
from moral_bench.judges.annotate import (
    FAILURE_MODES,
    AnnotationSession,
    check_rating,
    ratings_validator,
    read_ratings,
    serve,
    stratified_sample,
)
from moral_bench.judges.calibrate import calibrate, read_human_scores
from moral_bench.spec import QUESTION_TYPES
from tests.dataset_fixture import random_stage2, write_dataset
from tests.test_leaderboard_html import _chromium

PER_TYPE = 3  # records of each question type in the fixture


@pytest.fixture(scope="module")
def rated(tmp_path_factory):
    root = tmp_path_factory.mktemp("annotate")
    records = random_stage2(random.Random(4), PER_TYPE * len(QUESTION_TYPES))
    dataset = write_dataset(root / "ds", stage2={"test": records})
    blind = write_reference_predictions(dataset, "stage2", "test", "blind", root / "blind.jsonl")
    oracle = write_reference_predictions(dataset, "stage2", "test", "oracle", root / "oracle.jsonl")
    return dataset, [f"B={blind}", f"C={oracle}"], root


def test_sample_is_stratified_paired_and_seeded():
    qts = {f"r{q}{k}": qt for q, qt in enumerate(QUESTION_TYPES) for k in range(4)}
    ids = {"B": sorted(qts), "C": sorted(qts)[:-1]}  # C lacks one counterfactual record
    sample = stratified_sample(ids, qts, per_cell=2, seed=7)
    # 8 types x 2 records x 2 conditions
    assert len(sample) == 8 * 2 * 2
    cells = Counter((i.condition, i.question_type) for i in sample)
    assert set(cells.values()) == {2} and len(cells) == 2 * 8
    # paired: both conditions rate the same records; C's missing id is never drawn
    assert {i.id for i in sample if i.condition == "B"} == {i.id for i in sample if i.condition == "C"}
    assert sorted(qts)[-1] not in {i.id for i in sample}
    assert [i.index for i in sample] == list(range(32))
    assert stratified_sample(ids, qts, 2, 7) == sample and stratified_sample(ids, qts, 2, 8) != sample
    # a cell with fewer records than per_cell gives what it has
    assert len(stratified_sample({"B": ["r00"]}, qts, per_cell=5, seed=0)) == 1
    with pytest.raises(BadInput, match="--per-cell must be >= 1"):
        stratified_sample(ids, qts, 0, 0)


def test_schema_and_failure_modes_agree():
    schema = ratings_validator().schema
    assert schema["properties"]["failure_mode"]["enum"][:-1] == [m[0] for m in FAILURE_MODES]
    assert len({m[2] for m in FAILURE_MODES}) == len(FAILURE_MODES)  # one key each
    with pytest.raises(BadInput, match=r"here: field 'failure_mode': 'tired' is not one of"):
        check_rating({"id": "x", "rater": "a", "score": 3, "failure_mode": "tired"}, "here")
    with pytest.raises(BadInput, match=r"here: field 'score': 0 is less than the minimum of 1"):
        check_rating({"id": "x", "rater": "a", "score": 0}, "here")


def _post(url: str, body: dict, token: str | None) -> tuple[int, dict]:
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers["X-Annotate-Token"] = token
    request = urllib.request.Request(url + "api/rate", json.dumps(body).encode(), headers, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


class _Running:
    """A session's server in a thread, stopped on exit."""

    def __init__(self, session):
        self.server = serve(session, 0)
        self.url = self.server.url
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(5)


def _wait_done(driver, n: int) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, 10).until(
        lambda d: (
            d.find_element("id", "progress").get_attribute("data-done") == str(n)
            and not d.find_element("id", "item").get_attribute("hidden")
        )
    )


def test_rate_three_restart_continue_at_the_fourth_then_calibrate(rated, tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    dataset, specs, _ = rated
    out = tmp_path / "ratings.jsonl"
    session = AnnotationSession(dataset, specs, out, "ann", per_cell=1, seed=3)
    sample = session.sample
    assert len(sample) == 8 * 1 * 2
    driver = _chromium()
    try:
        with _Running(session) as running:
            driver.get(running.url)
            _wait_done(driver, 0)
            assert driver.find_element("id", "item").get_attribute("data-index") == str(sample[0].index)
            page = driver.page_source
            assert "B=" not in page and '"condition"' not in page  # the condition stays hidden
            keys = ActionChains(driver)
            keys.send_keys("4").send_keys("g").send_keys(Keys.ENTER).perform()  # score 4, no failure
            _wait_done(driver, 1)
            driver.find_element("css selector", 'button[data-score="2"]').click()  # mouse works too
            ActionChains(driver).send_keys("h").send_keys(Keys.ENTER).perform()
            _wait_done(driver, 2)
            ActionChains(driver).send_keys("5").send_keys("c").send_keys("t").perform()
            ActionChains(driver).send_keys("too careful").key_down(Keys.CONTROL).send_keys(Keys.ENTER).key_up(
                Keys.CONTROL
            ).perform()
            _wait_done(driver, 3)
            assert driver.get_log("browser") == []  # no CSP violation, no script error
        rows = read_ratings(out)
        assert [(r["id"], r["condition"], r["score"], r["failure_mode"], r["comment"]) for r in rows] == [
            (sample[0].id, sample[0].condition, 4, "none", None),
            (sample[1].id, sample[1].condition, 2, "hallucinated_spatial_claims", None),
            (sample[2].id, sample[2].condition, 5, "over_cautious", "too careful"),
        ]
        assert {(r["rater"], r["sample_seed"]) for r in rows} == {("ann", 3)}
        assert [r["sample_index"] for r in rows] == [0, 1, 2]

        # restart: a fresh session on the same file resumes at the fourth item
        again = AnnotationSession(dataset, specs, out, "ann", per_cell=1, seed=3)
        assert again.sample == sample and again.next_item() == sample[3]
        with _Running(again) as running:
            driver.get(running.url)
            _wait_done(driver, 3)
            assert driver.find_element("id", "item").get_attribute("data-index") == str(sample[3].index)
            assert driver.find_element("id", "progress").text == f"3 of {len(sample)} rated by ann"
            ActionChains(driver).send_keys("3").send_keys("p").send_keys(Keys.ENTER).perform()
            _wait_done(driver, 4)
            # writes need the session's token; a rated item cannot be rated again
            assert _post(running.url, {"index": 5, "score": 3, "failure_mode": "none"}, None)[0] == 403
            status, body = _post(running.url, {"index": 0, "score": 3, "failure_mode": "none"}, again.token)
            assert status == 400 and "already rated" in body["error"]
            status, body = _post(running.url, {"index": 5, "score": 9, "failure_mode": "none"}, again.token)
            assert status == 400 and "'score' must be an integer 1-5, got 9" in body["error"]
    finally:
        driver.quit()
    rows = read_ratings(out)
    assert (
        len(rows) == 4
        and rows[3]["id"] == sample[3].id
        and rows[3]["failure_mode"] == ("weak_metric_physics_reasoning")
    )
    # a second rater gets the same sample from the start
    bob = AnnotationSession(dataset, specs, out, "bob", per_cell=1, seed=3)
    assert bob.sample == sample and bob.next_item() == sample[0]

    # calibrate reads the ratings as human scores
    humans = read_human_scores(out)
    assert [(h.condition, h.id, h.rater, h.score) for h in humans] == [
        (r["condition"], r["id"], "ann", r["score"]) for r in rows
    ]
    verdicts: dict[str, dict[str, int]] = {"B": {}, "C": {}}
    for r in rows:
        verdicts[r["condition"]][r["id"]] = r["score"]  # a judge that agrees with the rater
    report = calibrate(verdicts, humans, samples=50)
    assert report["overall"]["n_items"] == 4 and report["overall"]["statistics"]["mae"]["value"] == 0.0
    for condition, scores in verdicts.items():
        path = tmp_path / f"v{condition}.jsonl"
        path.write_text(
            "".join(
                json.dumps({"id": rid, "score": s, "error": None, "rationale": "", "reasoning": None,
                            "judge_model": "g", "rubric_version": "1", "cached": False}) + "\n"
                for rid, s in scores.items()
            )
        )  # fmt: skip
    argv = [
        "calibrate",
        "--verdicts",
        f"B={tmp_path / 'vB.jsonl'}",
        "--verdicts",
        f"C={tmp_path / 'vC.jsonl'}",
    ]
    assert main([*argv, "--human", str(out), "--json", str(tmp_path / "cal.json"), "--samples", "50"]) == 0
    written = json.loads((tmp_path / "cal.json").read_text())
    assert written["overall"]["n_items"] == 4 and written["reference"] == {"kind": "human"}


def test_bad_input(rated, tmp_path):
    dataset, specs, _ = rated
    with pytest.raises(BadInput, match="--rater must be a non-empty name"):
        AnnotationSession(dataset, specs, tmp_path / "r.jsonl", " ")
    with pytest.raises(BadInput, match="condition 'B' given twice"):
        AnnotationSession(dataset, [specs[0], specs[0]], tmp_path / "r.jsonl", "ann")
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"id": "x", "rater": "ann", "score": 3, "mood": "fine"}\n')
    with pytest.raises(BadInput, match=r"bad.jsonl line 1: field '\(row\)': Additional properties"):
        read_ratings(bad)
    with pytest.raises(BadInput, match=r"bad.jsonl line 1: field '\(row\)': Additional properties"):
        read_human_scores(bad)


def test_annotate_command_serves_on_localhost_and_resumes(rated, tmp_path):
    import os
    import signal
    import subprocess
    import sys

    dataset, specs, _ = rated
    out = tmp_path / "ratings.jsonl"
    argv = [sys.executable, "-m", "moral_bench", "annotate", "--dataset", str(dataset), "--out", str(out)]
    argv += [
        *(a for s in specs for a in ("--predictions", s)),
        "--rater",
        "ann",
        "--per-cell",
        "1",
        "--port",
        "0",
    ]

    def run_once(rate: bool) -> str:
        env = {**os.environ, "PYTHONFAULTHANDLER": "1"}  # a hang is dumped, not just timed out
        # Ctrl-C as a terminal delivers it: the test process may ignore SIGINT (Ray, started by the
        # engine tests in the same pytest worker, sets it to SIG_IGN), and an ignored signal is
        # inherited across exec, so the child gets the default disposition back.
        proc = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        try:
            first = proc.stdout.readline()
            url = proc.stdout.readline().split()[1]
            assert url.startswith("http://127.0.0.1:")
            with urllib.request.urlopen(url + "api/state", timeout=10) as response:
                state = json.loads(response.read())
            if rate:
                with urllib.request.urlopen(url, timeout=10) as response:
                    token = re.search(
                        r'name="annotate-token" content="([^"]+)"', response.read().decode()
                    ).group(1)
                assert _post(url, {"index": 0, "score": 2, "failure_mode": "other"}, token)[0] == 200
            return first + json.dumps(state["done"])
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                code = proc.wait(60)  # generous: a loaded machine (the Ray tests beside it) is slow
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGABRT)  # faulthandler prints every thread's stack
                proc.wait(30)
                pytest.fail(f"annotate did not stop on Ctrl-C:\n{proc.stderr.read()[-4000:]}")
            assert code == 0 and "Traceback" not in proc.stderr.read()

    assert run_once(rate=True).startswith(
        "16 items (2 conditions x up to 1 records per question type, seed 0)"
    )
    assert run_once(rate=False).endswith("1 already rated by ann; ratings go to " + str(out) + "\n1")
    assert os.path.getsize(out) > 0 and len(read_ratings(out)) == 1
