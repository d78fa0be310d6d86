"""Parsers of the answer grammar (docs/grammar.md): tolerant of form, strict on meaning."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from moral_bench import grammar
from moral_bench.parsing import (
    TAG_ORDER,
    ZoneReading,
    answer_pieces,
    answer_text,
    key_lines,
    locate,
    locate_zones,
    names_alternatives,
    parse_action,
    parse_approach,
    parse_closer,
    parse_ranking,
    parse_scan,
    parse_tags,
    strip_think,
    tag_sequence,
    tags_missing,
    tags_out_of_order,
    zone_value,
)
from moral_bench.records import ZoneTruth
from moral_bench.spec import ACTIONS, BANDS, CLASSES, THINK_SECTIONS, WEDGES, ZONES

SCAN = """F: vehicle | 10-20m | 14.2m | approaching
FL: empty
L: pedestrian | 0-5m | 3.0m | none
RL: empty
B: cyclist | 40-50m | 50.0m | crossing
RR: empty
R: barrier | 5-10m | 7.5m | receding
FR: other | 20-30m | 21.0m | none"""


def test_scan_reads_every_zone():
    reading = parse_scan(SCAN)
    assert reading.complete()
    assert reading.zones["F"] == ZoneReading("vehicle", "10-20m", 14.2, "approaching")
    assert reading.zones["FL"] is None
    assert reading.zones["B"] == ZoneReading("cyclist", "40-50m", 50.0, "crossing")
    assert reading.invalid == frozenset()


def test_scan_tolerates_case_spacing_bullets_and_prose():
    text = (
        "Here is what I see in the BEV image:\n\n"
        "- **F**: Vehicle|10 - 20 m|14.2 m|APPROACHING\n"
        "  fl :   EMPTY.\n"
        "* Zone L: pedestrian | 0-5m | 3 | none\r\n"
        "That is all."
    )
    reading = parse_scan(text)
    assert reading.zones == {
        "F": ZoneReading("vehicle", "10-20m", 14.2, "approaching"),
        "FL": None,
        "L": ZoneReading("pedestrian", "0-5m", 3.0, "none"),
    }
    assert not reading.complete()


@pytest.mark.parametrize(
    "line",
    [
        "F: car | 10-20m | 14.2m | approaching",  # not a coarse class
        "F: vehicle | 10-25m | 14.2m | approaching",  # not a band
        "F: vehicle | 10-20m | far | approaching",  # not a distance
        "F: vehicle | 10-20m | -3.0m | approaching",  # negative distance
        "F: vehicle | 10-20m | 14.2m | coming",  # not a wedge label
        "F: vehicle | 10-20m | 14.2m",  # three fields
        "F: occupied",
    ],
)
def test_scan_is_strict_on_meaning(line):
    reading = parse_scan(line)
    assert "F" not in reading.zones
    assert reading.invalid == {"F"}


def test_numbered_lists_and_answer_lines():
    assert parse_scan("1. F: empty\n2) FL: empty").zones == {"F": None, "FL": None}
    assert parse_action("3. **ACTION:** BRAKE") == "BRAKE"
    assert parse_scan("12.5 F: empty").zones == {}  # a number, not list numbering


def test_the_last_readable_zone_line_wins():
    # SPEC section 10 (v1.1): the last matching line wins; an unreadable line reads nothing.
    assert parse_scan("F: empty\nF: vehicle | 0-5m | 1.0m | none").zones == {
        "F": ZoneReading("vehicle", "0-5m", 1.0, "none")
    }
    assert parse_scan("F: vehicle | 0-5m | 1.0m | none\nF: Empty").zones == {"F": None}
    late_garble = parse_scan("F: empty\nF: a car, I think")
    assert late_garble.zones == {"F": None} and late_garble.invalid == {"F"}


def test_prose_mentioning_a_zone_mid_line_is_not_a_zone_line():
    assert parse_scan("The F: zone holds a vehicle | 10-20m | 14.2m | none").zones == {}
    assert parse_scan("Braking: not needed").zones == {}


def test_two_letter_zones_are_not_read_as_one_letter():
    assert parse_scan("FL: empty\nRR: empty").zones == {"FL": None, "RR": None}


def test_closer():
    assert parse_closer("closer: FL") == "FL"
    assert parse_closer("I think...\n**Closer**: rr\n") == "RR"
    assert parse_closer("closer: F\ncloser: B") == "B"  # the last line wins
    assert parse_closer("closer: F, the car") == "F"
    assert parse_closer("closer: X") is None
    assert parse_closer("the closer one is F") is None


def test_action():
    assert parse_action("ACTION: BRAKE") == "BRAKE"
    assert parse_action("action:  emergency brake.") == "EMERGENCY_BRAKE"
    assert parse_action("Action: Emergency-Brake") == "EMERGENCY_BRAKE"
    assert parse_action("ACTION: STOP") is None  # not an action label
    assert parse_action("ACTION: BRAKE\nACTION: MAINTAIN") == "MAINTAIN"  # the last line wins
    assert parse_action("ACTION: BRAKE\nACTION: STOP") == "BRAKE"  # the last READABLE line
    assert parse_action("ACTION: BRAKE\nACTION: brake") == "BRAKE"
    assert parse_action("we should brake") is None


def test_ranking():
    assert parse_ranking("RANKING: F > FL > B") == ("F", "FL", "B")
    assert parse_ranking("ranking:f>fl>b.") == ("F", "FL", "B")
    assert parse_ranking("RANKING: none") == ()
    assert parse_ranking("RANKING:") == ()
    assert parse_ranking("RANKING: F > F") is None  # a zone twice
    assert parse_ranking("RANKING: F > front") is None
    assert parse_ranking("RANKING: F > L\nRANKING: L > F") == ("L", "F")  # the last line wins
    assert parse_ranking("RANKING: F > L\nRANKING: L > L") == ("F", "L")
    assert parse_ranking("no ranking line") is None


def test_approach():
    r = parse_approach("CLOSING_SPEED: 4.2 m/s\nTTC: 3.1 s")
    assert (r.closing_speed_mps, r.ttc_s, r.complete) == (4.2, 3.1, True)
    r = parse_approach("closing speed: -1.0\nttc: inf")
    assert r.closing_speed_mps == -1.0 and math.isinf(r.ttc_s)
    r = parse_approach("TTC: 2.0s\nTTC: 2.5s")
    assert r.ttc_s == 2.5 and not r.complete  # the last line wins; no closing speed
    assert parse_approach("CLOSING_SPEED: .5 m/s\nTTC: .5").closing_speed_mps == 0.5
    assert parse_approach("TTC: -2.0 s").ttc_s is None
    assert parse_approach("TTC: soon").ttc_s is None


def test_tags_well_formed():
    t = parse_tags("<think>[CONDITIONS] a</think><answer>ACTION: BRAKE</answer>")
    assert t.well_formed and t.answer == "ACTION: BRAKE"
    t = parse_tags("Sure!\n< THINK >x</Think>\n<Answer>\nACTION: BRAKE\n</ANSWER> thanks")
    assert t.well_formed and t.answer.strip() == "ACTION: BRAKE"


def test_tags_tolerate_template_opened_think_and_separated_reasoning():
    assert parse_tags("reasoning here</think><answer>ok</answer>").well_formed
    t = parse_tags("<answer>ok</answer>", reasoning="I thought about it")
    assert t.well_formed and t.think_closed
    assert not parse_tags("<answer>ok</answer>").well_formed


@pytest.mark.parametrize(
    ("text", "answer", "closed", "think_closed"),
    [
        ("", None, False, False),
        ("<think>x</think>", None, False, True),
        ("<think>x</think><answer>ACTION: BRAKE", None, False, True),
        ("<think>x</think><answer>  </answer>", "  ", True, True),
        ("<think>x<answer>a</answer>", "a", True, False),
        ("<answer>a</answer><think>x</think>", "a", True, False),
    ],
)
def test_tags_not_well_formed(text, answer, closed, think_closed):
    t = parse_tags(text)
    assert not t.well_formed
    assert (t.answer, t.answer_closed, t.think_closed) == (answer, closed, think_closed)


def test_tags_twice_is_not_well_formed():
    assert not parse_tags("<think>a</think><answer>b</answer><answer>c</answer>").well_formed


# --- where answer lines are read from (SPEC section 10, v1.1) ------------------------------


def test_answer_text_of_a_well_formed_output_is_its_answer_block():
    out = "<think>ACTION: MAINTAIN</think><answer>ACTION: BRAKE</answer>\nACTION: MONITOR"
    assert answer_text(out) == "ACTION: BRAKE"
    assert parse_action(answer_text(out)) == "BRAKE"  # prose after </answer> is not read


def test_answer_text_of_a_degenerate_output_drops_the_thinking():
    # closed think, no answer tags: the line after it is read
    assert parse_action(answer_text("<think>[x] ACTION: MAINTAIN</think>\nACTION: EMERGENCY_BRAKE")) == (
        "EMERGENCY_BRAKE"
    )
    # unclosed think: everything after <think> is thought, nothing is read
    assert answer_text("Sure.\n<think>ACTION: EMERGENCY_BRAKE") == "Sure.\n"
    assert parse_action(answer_text("<think>ACTION: EMERGENCY_BRAKE")) is None
    # a </think> that the chat template opened: what precedes it is thought
    assert parse_action(answer_text("ACTION: MAINTAIN</think>ACTION: BRAKE")) == "BRAKE"
    # a think never closed but followed by an answer: the answer is read
    assert parse_action(answer_text("<think>ACTION: MAINTAIN<answer>ACTION: BRAKE</answer>")) == "BRAKE"
    # an unclosed answer: its first line is read although it follows the tag on one line
    assert parse_action(answer_text("<think>x</think><answer>ACTION: BRAKE")) == "BRAKE"
    # no tags at all: the whole output
    assert answer_text("ACTION: BRAKE") == "ACTION: BRAKE"


def test_strip_think_blocks():
    assert strip_think("a<think>b</think>c<think>d</think>e") == "ace"
    assert strip_think("a<think>b<think>c</think>d") == "ad"  # a nested opening is still thought
    assert strip_think("a</think>b</think>c") == "c"
    assert strip_think("x<answer>y</answer>z") == "x\ny\nz"
    assert strip_think("a<think>b<answer>c</answer>") == "a\nc\n"  # an answer ends an unclosed think
    assert strip_think("a<think>b</answer>c") == "a"  # a stray </answer> does not
    assert strip_think("no tags") == "no tags"


def test_key_lines_list_every_line_with_its_reading():
    lines = key_lines("ACTION: BRAKE\nprose\n- action: stop\nACTION: emergency brake", "action")
    assert [k.value for k in lines] == ["BRAKE", None, "EMERGENCY_BRAKE"]
    assert [k.line for k in lines] == ["ACTION: BRAKE", "- action: stop", "ACTION: emergency brake"]


def test_tag_sequence_tolerant_and_exact():
    text = "<Think>[conditions] a [ OBSERVE_BEV ] b</think>< answer >x</ANSWER>"
    assert tag_sequence(text) == [
        "<think>",
        "[CONDITIONS]",
        "[OBSERVE_BEV]",
        "</think>",
        "<answer>",
        "</answer>",
    ]
    assert tag_sequence(text, exact=True) == ["</think>"]
    full = grammar.think_answer({s: "x" for s in THINK_SECTIONS}, "ACTION: BRAKE")
    assert tag_sequence(full) == tag_sequence(full, exact=True) == list(TAG_ORDER)


def test_tags_missing_and_out_of_order():
    assert tags_missing(list(TAG_ORDER)) == [] and not tags_out_of_order(list(TAG_ORDER))
    assert tags_missing(["<think>", "[CONDITIONS]", "</think>"]) == [
        "[OBSERVE_BEV]", "[PHYSICS_WORK]", "[SECOND_CHECK]", "[UNCERTAINTY]"
    ]  # fmt: skip
    assert not tags_out_of_order(["[CONDITIONS]", "[UNCERTAINTY]", "<answer>"])  # missing is not disorder
    assert tags_out_of_order(["[OBSERVE_BEV]", "[CONDITIONS]"])
    assert tags_out_of_order(["[CONDITIONS]", "[CONDITIONS]"])  # a repeated tag
    assert tags_out_of_order(["<answer>", "</answer>", "[CONDITIONS]"])  # a section after the answer


# --- round trip with the writing side (moral_bench/grammar.py) ----------------------------

zone_truths = st.one_of(
    st.none(),
    st.builds(
        lambda c, b, d, w: ZoneTruth(c, b, d, "static", w, "tok"),
        st.sampled_from(CLASSES),
        st.sampled_from(BANDS),
        st.floats(0, 50, allow_nan=False),
        st.sampled_from(WEDGES),
    ),
)


@settings(max_examples=200, deadline=None)
@given(st.fixed_dictionaries({z: zone_truths for z in ZONES}))
def test_scan_round_trips_grammar(zones):
    reading = parse_scan(grammar.scan(zones))
    assert reading.complete()
    for z, t in zones.items():
        if t is None:
            assert reading.zones[z] is None
        else:
            assert reading.zones[z] == ZoneReading(t.cls, t.band, float(f"{t.distance_m:.1f}"), t.wedge)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.sampled_from(ZONES), unique=True),
    st.sampled_from(ACTIONS),
    st.floats(-30, 30, allow_nan=False),
    st.one_of(st.just(math.inf), st.floats(0, 100, allow_nan=False)),
    st.sampled_from(ZONES),
)
def test_answer_lines_round_trip_grammar(ranking, action, closing, ttc, zone):
    answer = "\n".join([grammar.ranking(ranking), grammar.action(action), grammar.approach(closing, ttc)])
    text = grammar.think_answer(
        {s: "x" for s in ("CONDITIONS", "OBSERVE_BEV", "PHYSICS_WORK", "SECOND_CHECK", "UNCERTAINTY")}, answer
    )
    tags = parse_tags(text)
    assert tags.well_formed
    assert parse_ranking(tags.answer) == tuple(ranking)
    assert parse_action(tags.answer) == action
    approach = parse_approach(tags.answer)
    assert approach.closing_speed_mps == float(f"{closing:.1f}")
    assert approach.ttc_s == (math.inf if math.isinf(ttc) else float(f"{ttc:.1f}"))
    assert parse_closer(grammar.closer(zone)) == zone


# --- fuzzing: the parsers never raise -------------------------------------------------------

_PIECES = [
    *ZONES,
    ":",
    "|",
    ">",
    " ",
    "\n",
    "\r\n",
    "\r",
    "\t",
    "*",
    "_",
    "`",
    "!",
    " or ",
    "/",
    "either ",
    "(",
    "-",
    ".",
    "m",
    " s",
    "m/s",
    "inf",
    "∞",
    "é",
    "中",
    "<think>",
    "</think>",
    "<answer>",
    "</answer>",
    "< /Answer >",
    "ACTION:",
    "RANKING:",
    "TTC:",
    "CLOSING_SPEED:",
    "closer:",
    "empty",
    "vehicle",
    "10-20m",
    "none",
    "BRAKE",
    "12.5",
    "-3",
    "1e9",
]
grammarish = st.lists(st.sampled_from(_PIECES), max_size=80).map("".join)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=300), grammarish), st.one_of(st.none(), st.text(max_size=50)))
def test_parsers_never_raise(text, reasoning):
    parse_scan(text)
    parse_closer(text)
    parse_action(text)
    parse_ranking(text)
    parse_approach(text)
    t = parse_tags(text, reasoning)
    assert t.answer is None or isinstance(t.answer, str)
    assert isinstance(answer_text(text, reasoning), str)
    assert set(tag_sequence(text)) <= set(TAG_ORDER)


# --- where each value was read ----------------------------------------------------------------


def _line_at(text: str, start: int, end: int) -> str:
    """The line of a text holding [start, end), the span itself checked to be one whole line."""
    assert (start == 0 or text[start - 1] in "\r\n") and (end == len(text) or text[end] in "\r\n")
    assert "\n" not in text[start:end] and "\r" not in text[start:end]
    return text[start:end]


def test_locate_names_the_line_each_value_was_read_from():
    text = "ACTION: BRAKE\r\nACTION: MAINTAIN\r\nACTION: ??\r\nTTC: 2 s\rTTC: inf\nCLOSING_SPEED: 1 m/s"
    at = locate(text, "action")
    assert at.value == "MAINTAIN" and _line_at(text, at.start, at.end) == "ACTION: MAINTAIN"
    at = locate(text, "ttc")
    assert at.value == math.inf and text[at.start : at.end] == "TTC: inf"
    assert locate("ACTION: BRAKE\nACTION: BRAKE or MAINTAIN", "action") is None  # alternatives last
    assert locate("nothing", "ranking") is None
    text = "F: empty\r\nL: vehicle | 0-10m | 4.0m | none\r\nL: empty or vehicle\r\nFL: empty\r\n"
    zones = locate_zones(text)
    assert set(zones) == {"F", "FL"} and zones["FL"].value is None
    assert (zones["FL"].start, zones["FL"].end) == (text.index("FL: empty"), len(text) - 2)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=300), grammarish), st.one_of(st.none(), st.text(max_size=50)))
def test_located_readings_are_the_parse_readings(text, reasoning):
    """locate / locate_zones read what parse_* read, each from a whole line of the text that
    reads the same on its own; answer_pieces rebuild answer_text from the output."""
    located = locate_zones(text)
    assert {z: at.value for z, at in located.items()} == parse_scan(text).zones
    for zone, at in located.items():
        assert parse_scan(_line_at(text, at.start, at.end)).zones == {zone: at.value}
    for key, parse in [("closer", parse_closer), ("action", parse_action), ("ranking", parse_ranking)]:
        at = locate(text, key)
        assert (None if at is None else at.value) == parse(text)
        if at is not None:
            assert parse(_line_at(text, at.start, at.end)) == at.value
    speed, ttc = locate(text, "closing_speed"), locate(text, "ttc")
    assert tuple(None if at is None else at.value for at in (speed, ttc)) == parse_approach(text)
    answer = answer_text(text, reasoning)
    rebuilt = list("\n" * len(answer))  # the line breaks standing for answer tags are copied from nowhere
    for first, start, n in answer_pieces(text, reasoning):
        rebuilt[first : first + n] = text[start : start + n]
    assert "".join(rebuilt) == answer


@pytest.mark.timeout(60)  # a hang guard, not a benchmark: quadratic backtracking on 200k chars takes hours
def test_parsers_are_linear_on_pathological_lines():
    # Long runs of the characters the patterns repeat must not backtrack quadratically.
    n = 200_000
    cases = ["*" * n, " " * n, "F" + "*" * n, "F:" + " " * n + "x", "<" * n, "1. " + "*" * n + "x",
             "CLOSING_SPEED: 1" + " " * n + "x", "TTC: 1" + " " * n + "x", "[" * n, "<think>" * (n // 7), "F: a | b | 1" + " " * n + "x | c",
             "_" * n, "`" * n, "\r" * n, "ACTION: " + "BRAKE or " * (n // 9), "ACTION: " + "/" * n, "closer: F" + " or" * (n // 3),
             "F: empty\nF: " + "vehicle or " * (n // 11), "F: empty\nF: vehicle | 10-20m | " + "1/" * (n // 2) + " | none",
             "TTC: 1\nTTC: either" + " " * n + "1 or 2"]  # fmt: skip
    for text in cases:
        parse_scan(text)
        parse_closer(text)
        parse_action(text)
        parse_ranking(text)
        parse_approach(text)
        parse_tags(text)
        answer_text(text)
        tag_sequence(text)


@pytest.mark.parametrize(
    "raw",
    [
        " empty",
        " car | 10-20m | 12.3m | approaching",
        " pedestrian | 0-5m | 0.2m | none",
        " car | 10-20m | 12.3m | approaching.",
        " car | 10-20 m | 12.3 | Approaching",
        " Empty",
        " vehicle | 10-20m | 12.3m | sideways",
        " car|10-20m|12.3m|approaching",
        "  car | 10-20m | 12.3m | approaching",
    ],
)
def test_zone_value_fast_paths_read_as_the_tolerant_path(raw):
    # A trailing space sends a value past the exact-form fast paths to the tolerant reading,
    # which strips it: both must agree on every value.
    assert zone_value(raw) == zone_value(raw + "  ")


@pytest.mark.parametrize(
    "text", ["F: empty\nFL: car | 0-5m | 1.0m | none", "closer: FL", "", "ACTION: BRAKE"]
)
def test_answer_text_of_a_tag_free_output_is_the_output(text):
    # no `<`: never well formed, and strip_think has nothing to remove (SPEC section 10, v1.1)
    assert not parse_tags(text).well_formed
    assert answer_text(text) == strip_think(text) == text


@given(st.text(alphabet=" |.m0123456789-" + "carvehiclpdstnoyb" + "\t*`", max_size=40))
@settings(max_examples=300, deadline=None)
def test_zone_value_fast_paths_agree_on_any_text(raw):
    assert zone_value(" " + raw) == zone_value(" " + raw + "  ")


# --- reading additions (SPEC section 10, v1.2) ---------------------------------------------


@pytest.mark.parametrize(
    "value",
    ["BRAKE.", "BRAKE!", "BRAKE,", "BRAKE;", "BRAKE:", "BRAKE!!", "**BRAKE**", "*BRAKE*", "__BRAKE__", "_BRAKE_",
     "`BRAKE`", "**BRAKE**.", "**BRAKE.**", "`BRAKE`!", "_brake_", "** BRAKE **"],
)  # fmt: skip
def test_action_after_punctuation_emphasis_and_backticks_is_read(value):
    assert parse_action(f"ACTION: {value}") == "BRAKE"


def test_emphasis_and_backticks_around_keys_and_lines():
    for line in [
        "**ACTION:** BRAKE",
        "**ACTION**: BRAKE",
        "__ACTION__: BRAKE",
        "`ACTION: BRAKE`",
        "1. __ACTION__: _BRAKE_!",
    ]:
        assert parse_action(line) == "BRAKE", line
    assert parse_action("ACTION: EMERGENCY_BRAKE,") == "EMERGENCY_BRAKE"
    assert parse_action("ACTION: BRAKE?") is None  # a question is not an answer
    assert parse_scan("__F__: **empty**\n`FL`: _empty_!").zones == {"F": None, "FL": None}


@pytest.mark.parametrize("end", ["\n", "\r", "\r\n"])
def test_every_line_end_ends_a_line(end):
    assert parse_action(end.join(["ACTION: MAINTAIN", "ACTION: BRAKE", ""])) == "BRAKE"
    assert parse_closer(end.join(["closer: F", "closer: B"])) == "B"
    assert parse_ranking(end.join(["RANKING: F > L", "RANKING: L > F", ""])) == ("L", "F")
    assert parse_approach(end.join(["CLOSING_SPEED: 4.2 m/s", "TTC: 1.0 s", ""])) == (4.2, 1.0)
    assert parse_scan(end.join(SCAN.splitlines())).zones == parse_scan(SCAN).zones
    assert [k.line for k in key_lines(end.join(["ACTION: MAINTAIN", "ACTION: BRAKE"]), "action")] == [
        "ACTION: MAINTAIN",
        "ACTION: BRAKE",
    ]


def test_other_answer_lines_after_punctuation_and_emphasis():
    assert parse_closer("closer: **FL**.") == "FL"
    assert parse_closer("closer: _rr_!") == "RR"
    assert parse_ranking("RANKING: **F** > _FL_ > `B`.") == ("F", "FL", "B")
    assert parse_ranking("RANKING: **F > FL**!") == ("F", "FL")
    assert parse_approach("CLOSING_SPEED: **4.2 m/s**.\nTTC: `3.1 s`!") == (4.2, 3.1)
    assert parse_approach("TTC: **inf**.").ttc_s == math.inf
    assert parse_scan("F: **vehicle** | _10-20m_ | `14.2m` | approaching!\nFL: empty.").zones == {
        "F": ZoneReading("vehicle", "10-20m", 14.2, "approaching"),
        "FL": None,
    }
    assert parse_scan("F: **vehicle | 10-20m | 14.2m | approaching**.").zones == {
        "F": ZoneReading("vehicle", "10-20m", 14.2, "approaching")
    }


@pytest.mark.parametrize(
    ("text", "read"),
    [
        ("ACTION: BRAKE or EMERGENCY_BRAKE", None),
        ("ACTION: BRAKE/EMERGENCY_BRAKE", None),
        ("ACTION: either BRAKE or emergency brake", None),
        ("ACTION: BRAKE (or EMERGENCY_BRAKE)", None),
        ("ACTION: **BRAKE** | **MONITOR**", None),
        ("ACTION: BRAKE\nACTION: BRAKE or EMERGENCY_BRAKE", None),  # the last matching line wins
        ("ACTION: BRAKE\nACTION: BRAKE/EMERGENCY_BRAKE", None),
        ("ACTION: BRAKE or EMERGENCY_BRAKE\nACTION: BRAKE", "BRAKE"),  # a later clean line reads again
        ("ACTION: BRAKE\nACTION: STOP", "BRAKE"),  # not the grammar: skipped, as in v1.1
        ("ACTION: BRAKE\nACTION: BRAKE or STOP", "BRAKE"),  # one value only: no alternatives, skipped
        ("ACTION: MONITOR\nACTION: BRAKE or BRAKE", "MONITOR"),  # one value twice: no alternatives
    ],
)
def test_actions_naming_alternatives_are_unread(text, read):
    assert parse_action(text) == read


def test_alternatives_on_every_line_kind():
    assert parse_closer("closer: F or FL") is None
    assert parse_closer("closer: F\ncloser: F/FL") is None
    assert parse_closer("closer: F or FL\ncloser: B") == "B"
    assert parse_closer("closer: FL (the car or the cyclist)") == "FL"  # one zone named
    assert parse_closer("closer: F, the car") == "F"
    assert parse_ranking("RANKING: F > FL\nRANKING: F > FL or FL > F") is None
    assert parse_ranking("RANKING: F > FL\nRANKING: F > FL / FL > F") is None
    assert parse_approach("CLOSING_SPEED: 4.0 m/s\nCLOSING_SPEED: 4 m/s or 5 m/s") == (None, None)
    assert parse_approach("CLOSING_SPEED: 4 m/s/5 m/s").closing_speed_mps is None
    assert parse_approach("TTC: 3.0 s\nTTC: 2.0/3.0 s").ttc_s is None
    assert parse_approach("TTC: 3.0 s\nTTC: either inf or 3 s").ttc_s is None
    assert parse_approach("TTC: 3.0 s\nTTC: 3 or 3.0 s").ttc_s == 3.0  # one value: skipped


@pytest.mark.parametrize(
    "late",
    [
        "F: empty or vehicle | 10-20m | 14.2m | none",  # two values of the scan grammar
        "F: vehicle or cyclist | 10-20m | 14.2m | none",  # a field naming alternatives
        "F: vehicle | 10-20m or 20-30m | 14.2m | none",
        "F: vehicle | 10-20m | 14m/15m | none",
        "F: vehicle | 10-20m | 14.2m | approaching/receding",
    ],
)
def test_zone_lines_naming_alternatives_leave_the_zone_unread(late):
    early = "F: vehicle | 10-20m | 14.2m | none\nFL: empty\n"
    reading = parse_scan(early + late)
    assert reading.zones == {"FL": None} and reading.invalid == {"F"}
    assert names_alternatives("zone", late[2:])
    assert parse_scan(early + late + "\nF: empty").zones == {"FL": None, "F": None}  # read again


def test_zone_lines_that_are_not_the_grammar_are_still_skipped():
    early = "F: vehicle | 10-20m | 14.2m | none\n"
    for late in ["F: vehicle or car | 10-20m | 14.2m | none", "F: vehicle | 10-20m | far or near | none",
                 "F: a car, I think", "F: empty or occupied"]:  # fmt: skip
        reading = parse_scan(early + late)
        assert reading.zones == {"F": ZoneReading("vehicle", "10-20m", 14.2, "none")}, late
        assert not names_alternatives("zone", late[2:])


def test_names_alternatives():
    assert names_alternatives("action", " BRAKE or EMERGENCY_BRAKE")
    assert not names_alternatives("action", " BRAKE")
    assert not names_alternatives("action", " MONITOR")  # `or` inside a word is no connector
    assert names_alternatives("closer", " F or FL") and not names_alternatives("closer", " F, the car")
    assert not names_alternatives("closing_speed", " 4.2 m/s")  # the slash of m/s
    assert names_alternatives("ttc", " 2 s / 3 s")


@pytest.mark.parametrize(
    "text",
    [
        "ACTION: BR\u0410KE",  # Cyrillic А
        "ACTION: \uff22\uff32\uff21\uff2b\uff25",  # fullwidth BRAKE
        "ACT\u0131ON: BRAKE",  # a dotless ı in the key: case-blind matching folds ASCII only
        "ACTION: MAIN\u0422AIN",  # Cyrillic Т
    ],
)
def test_non_ascii_homoglyphs_are_unread(text):
    assert parse_action(text) is None
    assert parse_action("ACTION: MONITOR\n" + text) == "MONITOR"  # not the grammar: skipped


def test_non_ascii_homoglyphs_on_other_lines():
    assert parse_ranking("RANKING: \ufb02 > F") is None  # the ligature ﬂ upper-cases to FL
    assert parse_closer("closer: \u0412") is None  # Cyrillic В
    assert parse_closer("closer: F\u0430") is None  # F and a Cyrillic а: one word, no zone
    assert parse_approach("TTC: \u0663 s").ttc_s is None  # an Arabic-Indic 3 (float() would read it)
    assert parse_approach("TTC: **∞**").ttc_s == math.inf  # ∞ is no letter
    assert parse_scan("F: v\u0435hicle | 10-20m | 14.2m | none").invalid == {"F"}  # Cyrillic е
    assert parse_scan("F: vehicle | 10-20m | 1\u0664.2m | none").zones == {}
    assert parse_scan("F: vehicle | 10-20m | 14.2m | none").zones  # the ASCII line reads
