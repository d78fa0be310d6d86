"""Leaderboard figures: PNG, deterministic bytes, no metadata, and drawn from the data."""

from __future__ import annotations

import dataclasses
import struct
import zlib
from pathlib import Path

import pytest

from moral_bench.leaderboard import figures
from moral_bench.leaderboard.paper import load_paper
from moral_bench.leaderboard.store import Store, load_store

RESULTS = Path(__file__).parent / "data" / "results"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def chunks(png: bytes) -> list[tuple[bytes, bytes]]:
    """(type, data) of every PNG chunk, CRCs checked (an independent reader, not matplotlib's)."""
    assert png[:8] == PNG_SIGNATURE
    out, pos = [], 8
    while pos < len(png):
        (length,) = struct.unpack(">I", png[pos : pos + 4])
        kind, data = png[pos + 4 : pos + 8], png[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", png[pos + 8 + length : pos + 12 + length])
        assert crc == zlib.crc32(kind + data)
        out.append((kind, data))
        pos += 12 + length
    return out


@pytest.fixture(scope="module")
def store():
    return load_store([RESULTS])


@pytest.fixture(scope="module")
def rendered(store):
    return figures.render_figures(store, load_paper())


def test_every_figure_is_a_png_of_the_stated_size(rendered):
    assert list(rendered) == [name for name, _ in figures.FIGURES]
    sizes = {}
    for name, png in rendered.items():
        kinds = [k for k, _ in chunks(png)]
        assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND"
        width, height = struct.unpack(">II", dict(chunks(png))[b"IHDR"][:8])
        sizes[name] = (width, height)
    # figsize (inches) x DPI 110: one bar per judged run with a composite (tiny-B; the oracle's and
    # blind's are null: an unjudged record each), no paper bars -> max(5.0, 1.1 * 1 + 2) in
    assert sizes["composite_by_condition.png"] == (round(5.0 * 110), round(3.6 * 110))
    # three Stage-2 runs with a confusion matrix -> one row of three panels: 3.0 * 3 + 0.4 in
    assert sizes["action_confusion.png"] == (round(9.4 * 110), round(3.3 * 110))
    assert sizes["ring_accuracy_by_band.png"] == (660, 396)


def test_no_metadata_no_timestamp(rendered):
    for name, png in rendered.items():
        kinds = {k for k, _ in chunks(png)}
        assert not kinds & {b"tEXt", b"iTXt", b"zTXt", b"tIME"}, name


def test_same_store_same_bytes(store, rendered):
    again = figures.render_figures(store, load_paper())
    assert again == rendered


def test_figures_follow_the_data(store, rendered):
    runs = list(store.runs)
    k = next(i for i, r in enumerate(runs) if r.name == "oracle" and r.config == "stage2")
    runs[k] = dataclasses.replace(runs[k], judge=dataclasses.replace(runs[k].judge, composite=0.5))
    changed = Store(runs=runs, calibrations=store.calibrations)
    paper = load_paper()
    assert figures.composite_by_condition(changed) != rendered["composite_by_condition.png"]
    assert figures.ring_accuracy_by_band(changed, paper) == rendered["ring_accuracy_by_band.png"]
    # the paper's composites are not drawn beside ours (SPEC section 10): with or without the paper
    assert (
        figures.render_figures(store, None)["composite_by_condition.png"]
        == rendered["composite_by_condition.png"]
    )
    assert figures.ring_accuracy_by_band(store, None) != rendered["ring_accuracy_by_band.png"]  # paper x
    # the paper's Table III rows outline the radar only beside judged runs
    assert figures.per_question_radar(store, None) != rendered["per_question_radar.png"]
    unjudged = Store(runs=[dataclasses.replace(r, judge=None) for r in store.runs])
    assert figures.per_question_radar(unjudged, paper) == figures.per_question_radar(unjudged, None)


def test_empty_store_and_awkward_names_still_render(store):
    empty = figures.render_figures(Store(), None)
    assert all(png[:8] == PNG_SIGNATURE for png in empty.values())
    runs = [dataclasses.replace(r, name="cost $5 $x^2$ " + "long" * 20) for r in store.runs]
    odd = figures.render_figures(Store(runs=runs), None)  # `$` is text, not mathtext
    assert all(png[:8] == PNG_SIGNATURE for png in odd.values())


def test_radar_falls_back_to_parse_rate_without_a_judge(store):
    runs = [dataclasses.replace(r, judge=None) for r in store.runs]
    unjudged = figures.per_question_radar(Store(runs=runs))
    assert unjudged != figures.per_question_radar(store)


def test_composite_figure_has_one_bar_per_run_with_a_composite(store):
    """A null composite (an unjudged record under the policy null) draws no bar, never a 0 bar."""
    runs = [r for r in store.stage("stage2") if r.judge is not None]
    scored = [dataclasses.replace(r, judge=dataclasses.replace(r.judge, composite=0.5)) for r in runs]
    png = figures.composite_by_condition(Store(runs=scored))
    width, _ = struct.unpack(">II", dict(chunks(png))[b"IHDR"][:8])
    assert width == round(max(5.0, 1.1 * len(scored) + 2) * 110) == round(5.3 * 110)  # three bars
    nulls = [dataclasses.replace(r, judge=dataclasses.replace(r.judge, composite=None)) for r in runs]
    assert figures.composite_by_condition(Store(runs=nulls)) == figures.composite_by_condition(Store())


def test_radar_leaves_a_null_question_out_rather_than_at_zero(store):
    runs = [r for r in store.stage("stage2") if r.judge is not None][:1]

    def with_q5(value):
        judge = runs[0].judge
        per_question = (
            {**judge.per_question, "decision": value}
            if value is not None
            else {k: v for k, v in judge.per_question.items() if k != "decision"}
        )
        return Store(
            runs=[dataclasses.replace(runs[0], judge=dataclasses.replace(judge, per_question=per_question))]
        )

    assert figures.per_question_radar(with_q5(None)) != figures.per_question_radar(with_q5(0.0))
