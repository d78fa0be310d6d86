"""Which stage-2 questions a split keeps (SPEC section 7).

In `train`, `stratify` balances the decision (Q5) and counterfactual (Q8) questions by truth
action; in `validation` and `test`, `balance` keeps the same n records of every question type
(v1.1), Q5/Q8 stratified by action (v1.2: Q5 by `--action-mix`), distinct frames while they last;
`eval_summary` records what an evaluation split ended up holding.
"""

from __future__ import annotations

import dataclasses
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from moral_bench.builders import prompts
from moral_bench.errors import BadInput
from moral_bench.spec import (
    ACTION_MIXES,
    ACTIONS,
    DEFAULT_ACTION_MIX,
    EVAL_PER_TYPE,
    PAPER_EB_RECORDS,
    PAPER_Q5_RECORDS,
    QUESTION_TYPES,
)

if TYPE_CHECKING:
    from moral_bench.builders.stage2 import Question

_STRATIFY_FACTOR = 2
"""Stratification cap: each action keeps at most this many times the count of the rarest
non-zero action (separately for decision and counterfactual questions)."""
STRATIFIED_TYPES = ("decision", "counterfactual")


# --- stratification (train) ------------------------------------------------------------------------


def stratify(questions: Sequence[Question], seed: int) -> list[Question]:
    """Balance Q5 and Q8 questions by truth action (keep all others): separately for each, an action
    keeps min(n_a, _STRATIFY_FACTOR * smallest non-zero n_a), first by rank within its frame (the
    cap spreads over frames), then stable hash, then id. Sorted by id."""
    ordered = sorted(questions, key=lambda q: q.id)
    kept = [q for q in ordered if q.question_type not in STRATIFIED_TYPES]
    for qt in STRATIFIED_TYPES:
        by_action: dict[str, list[Question]] = defaultdict(list)
        for q in ordered:
            if q.question_type == qt:
                by_action[q.truth_action].append(q)
        if not by_action:
            continue
        cap = _STRATIFY_FACTOR * min(len(v) for v in by_action.values())
        for group in by_action.values():
            seen: dict[str, int] = defaultdict(int)
            ranked = []
            for q in group:  # group is in id order, so per-frame ranks are deterministic
                ranked.append((seen[q.sample_token], prompts.stable_hash(seed, "stratify", q.id), q.id, q))
                seen[q.sample_token] += 1
            kept.extend(item[-1] for item in sorted(ranked, key=lambda r: r[:3])[:cap])
    return sorted(kept, key=lambda q: q.id)


# --- the balanced evaluation set (SPEC section 7, v1.1) -------------------------------------------


EVAL_SPLITS = ("validation", "test")
"""Splits whose stage-2 records are chosen by `balance` (equal n per type); `train` uses `stratify`."""


def _check_action_mix(action_mix: object) -> str:
    if action_mix not in ACTION_MIXES:
        raise BadInput(f"--action-mix must be one of {', '.join(ACTION_MIXES)}, got {action_mix!r}")
    return action_mix


@dataclass(frozen=True)
class EvalSetConfig:
    """The evaluation splits' stage-2 records per question type (`--eval-per-type`; None: n =
    min(EVAL_PER_TYPE, frames of the split)) and the truth-action mix of their decision records
    (`--action-mix`, see `target_actions`); SPEC section 7, v1.1 and v1.2. BadInput naming the
    option when built with a bad one."""

    per_type: int | None = None
    action_mix: str = DEFAULT_ACTION_MIX

    def __post_init__(self) -> None:
        value = self.per_type
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise BadInput(
                f"--eval-per-type must be a positive number of records per question type, got {value!r}"
            )
        _check_action_mix(self.action_mix)

    def n(self, frames: int) -> int:
        """The target records per question type of a split of `frames` selected keyframes."""
        return self.per_type if self.per_type is not None else min(EVAL_PER_TYPE, frames)


def paper_eb_records(n: int) -> int:
    """EMERGENCY_BRAKE records of n decision records under the paper's mix: the paper's 161 of 288,
    floor(n x 161 / 288 + 0.5) (integer arithmetic: halves round up)."""
    return (2 * n * PAPER_EB_RECORDS + PAPER_Q5_RECORDS) // (2 * PAPER_Q5_RECORDS)


def _even(n: int, actions: Sequence[str]) -> dict[str, int]:
    """n split over `actions` as evenly as possible, the leftover records to the first ones."""
    base, left = divmod(n, len(actions))
    return {a: base + (i < left) for i, a in enumerate(actions)}


def target_actions(action_mix: str, n: int, achieved: Mapping[str, int] | None = None) -> dict[str, int]:
    """The records per truth action (ACTIONS order) that `action_mix` aims at for n records: `paper`
    paper_eb_records(n) EMERGENCY_BRAKE, the rest even over the others (n = 288: 43, 42, 42, 161);
    `even` n // 4 each, the leftovers to the actions `achieved` supplied most beyond n // 4, then the
    more severe (the even split nearest to what was achieved: no false shortfall)."""
    _check_action_mix(action_mix)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"target_actions: n must be a non-negative int, got {n!r}")
    if action_mix == "paper":
        eb = paper_eb_records(n)
        return {**_even(n - eb, ACTIONS[:-1]), ACTIONS[-1]: eb}
    base, left = divmod(n, len(ACTIONS))
    got = achieved or {}
    order = sorted(ACTIONS, key=lambda a: (got.get(a, 0) <= base, -got.get(a, 0), -ACTIONS.index(a)))
    extra = set(order[:left])
    return {a: base + (a in extra) for a in ACTIONS}


def mix_of(question_type: str, action_mix: str) -> str:
    """The mix a stratified type is drawn by: decision (Q5) the chosen one, counterfactual (Q8) `even`."""
    return action_mix if question_type == "decision" else "even"


def _eval_key(seed: int, q) -> tuple[int, str]:
    return prompts.stable_hash(seed, "eval", q.id), q.id


def _pick_stratified(
    questions: Sequence, n: int, uses: Counter, seed: int, targets: Mapping[str, int] | None = None
) -> list:
    """Up to n questions of one stratified type, one pick at a time: among the frames that gave it
    fewest, the action furthest below its target (None: equal targets; ties: fewest open, then the
    more severe), there the frame least used by every pick so far (ties by stable hash of id)."""
    offset = {a: 0 for a in ACTIONS} if targets is None else {a: targets.get(a, 0) for a in ACTIONS}
    remaining = sorted(questions, key=lambda q: _eval_key(seed, q))
    level_of: Counter = Counter()
    counts: Counter = Counter()
    picked = []
    while remaining and len(picked) < n:
        level = min(level_of[q.sample_token] for q in remaining)
        open_by_action: dict[str, list[int]] = defaultdict(list)
        for i, q in enumerate(remaining):
            if level_of[q.sample_token] == level:
                open_by_action[q.truth_action].append(i)
        action = min(
            open_by_action, key=lambda a: (counts[a] - offset[a], len(open_by_action[a]), -ACTIONS.index(a))
        )
        # min() keeps the first of equal keys and the lists are in stable-hash order: seeded ties
        index = min(open_by_action[action], key=lambda i: uses[remaining[i].sample_token])
        choice = remaining.pop(index)
        picked.append(choice)
        level_of[choice.sample_token] += 1
        counts[action] += 1
        uses[choice.sample_token] += 1
    return picked


def _pick_spread(questions: Sequence, n: int, uses: Counter, seed: int) -> list:
    """Up to n questions of one unstratified type: layer L holds the (L+1)-th question (stable-hash
    order) of every frame that has one; layers are used in turn, so frames repeat only when none
    is left unused, and within a layer the frames used least by every pick so far come first."""
    by_frame: dict[str, list] = defaultdict(list)
    for q in sorted(questions, key=lambda q: _eval_key(seed, q)):
        by_frame[q.sample_token].append(q)
    picked: list = []
    level = 0
    while len(picked) < n:
        layer = [qs[level] for qs in by_frame.values() if len(qs) > level]
        if not layer:
            break
        # one question per frame in a layer: the uses counted before it order the whole layer
        layer.sort(key=lambda q: (uses[q.sample_token], *_eval_key(seed, q)))
        for q in layer[: n - len(picked)]:
            picked.append(q)
            uses[q.sample_token] += 1
        level += 1
    return picked


def balance(questions: Sequence, n: int, seed: int, action_mix: str = DEFAULT_ACTION_MIX) -> list:
    """The evaluation-split questions (or QuestionKeys) to keep, n per type (SPEC section 7, v1.1, v1.2):
    Q5 towards `target_actions(action_mix, n)` and Q8 evenly first (`_pick_stratified`), then the
    other types from the least-used frames (`_pick_spread`); a type short of n keeps all it has.
    Seeded by stable hash, sorted by id; `even` picks exactly as v1.1 did."""
    _check_action_mix(action_mix)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"balance: n must be a non-negative int, got {n!r}")
    by_type: dict[str, list] = defaultdict(list)
    for q in questions:
        if q.question_type not in QUESTION_TYPES:
            raise ValueError(f"question {q.id}: unknown question_type {q.question_type!r}")
        by_type[q.question_type].append(q)
    uses: Counter = Counter()  # frame -> questions kept from it, every type
    kept = []
    for qt in STRATIFIED_TYPES:
        # the even mix serves the action with the fewest picks: equal targets (None)
        targets = target_actions("paper", n) if mix_of(qt, action_mix) == "paper" else None
        kept.extend(_pick_stratified(by_type[qt], n, uses, seed, targets))
    for qt in QUESTION_TYPES:
        if qt not in STRATIFIED_TYPES:
            kept.extend(_pick_spread(by_type[qt], n, uses, seed))
    return sorted(kept, key=lambda q: q.id)


@dataclass(frozen=True)
class EvalSplitSummary:
    """What one evaluation split holds (manifest `eval_per_type`, the card): the target n, records
    per question type, the frames they span, the achieved truth-action mix of Q5/Q8 (`actions`),
    per type the records `balance` chose before the teacher's rejections (`chosen`); v1.2: the
    --action-mix, per stratified type its `target_actions` for n and the `shortfall` of the chosen
    records against it (`action_shortfall`)."""

    n: int
    frames: int
    frames_used: int
    records: dict[str, int]
    actions: dict[str, dict[str, int]]
    chosen: dict[str, int]
    action_mix: str = DEFAULT_ACTION_MIX
    target_actions: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)
    shortfall: dict[str, int] = dataclasses.field(default_factory=dict)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def short_types(self) -> list[str]:
        """Question types built with fewer than n records (the split could not reach n)."""
        return [qt for qt, c in self.records.items() if c < self.n]


def action_shortfall(target: Mapping[str, int], achieved: Mapping[str, int]) -> int:
    """Records of `target` not supplied at their action: the sum of max(0, target - achieved)."""
    return sum(max(0, t - achieved.get(a, 0)) for a, t in target.items())


def _type_counts(questions: Sequence) -> dict[str, int]:
    counts = Counter(q.question_type for q in questions)
    return {qt: counts[qt] for qt in QUESTION_TYPES}


def _action_counts(questions: Sequence) -> dict[str, dict[str, int]]:
    counts = {qt: {a: 0 for a in ACTIONS} for qt in STRATIFIED_TYPES}
    for q in questions:
        if q.question_type in counts:
            counts[q.question_type][q.truth_action] += 1
    return counts


def eval_summary(
    questions: Sequence,
    n: int,
    frames: int,
    chosen: Sequence | None = None,
    action_mix: str = DEFAULT_ACTION_MIX,
) -> EvalSplitSummary:
    """Summarise the accepted questions of one evaluation split of `frames` keyframes; `chosen`
    are the questions `balance` kept before the teacher answered (None: the same as `questions`)."""
    _check_action_mix(action_mix)
    picked = questions if chosen is None else chosen
    supplied = _action_counts(picked)
    targets = {qt: target_actions(mix_of(qt, action_mix), n, supplied[qt]) for qt in STRATIFIED_TYPES}
    return EvalSplitSummary(
        n=n,
        frames=frames,
        frames_used=len({q.sample_token for q in questions}),
        records=_type_counts(questions),
        actions=_action_counts(questions),
        chosen=_type_counts(picked),
        action_mix=action_mix,
        target_actions=targets,
        shortfall={qt: action_shortfall(targets[qt], supplied[qt]) for qt in STRATIFIED_TYPES},
    )
