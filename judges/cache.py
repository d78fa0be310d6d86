"""Verdict cache: the one response cache (moral_bench/cache.py: SQLite in WAL mode, keyed by
content) holding the judge's verdicts (SPEC section 11).

key = sha256 of the seven parts (judge model id, rubric version, guardrail settings, sampling
parameters, record id, candidate output, SHA-256 of what the judge is shown: the prompt with the
truth and both images, judges.prompt.JudgePrompt.sha256), each written as
`<length in characters>:<text>` (moral_bench.cache.content_key), the two settings mappings as
canonical JSON. A rebuilt dataset whose truth or images changed therefore never reuses a verdict.
Only successful verdicts are stored; judge errors never are. A corrupt file raises CorruptCache
(exit 2) naming it and how to reset it.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench.cache import ResponseStore, content_key


def canonical_json(value: Mapping) -> str:
    """A mapping as one canonical JSON text (sorted keys, no spaces): equal settings, equal text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


@dataclass(frozen=True)
class VerdictKey:
    """The judge-side parts of a verdict's key, fixed for a run: the judge model id, the rubric
    version, the guardrail settings (judges.summary.rubric_guardrail_settings) and the sampling
    parameters (the backend's `sampling`)."""

    judge_model: str
    rubric_version: str
    guardrails: Mapping
    sampling: Mapping
    _settings: tuple[str, str] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "_settings", (canonical_json(self.guardrails), canonical_json(self.sampling))
        )

    def of(self, record_id: str, candidate: str, shown_sha256: str) -> str:
        """sha256 hex of one verdict's content identity."""
        guardrails, sampling = self._settings
        return content_key(
            self.judge_model, self.rubric_version, guardrails, sampling, record_id, candidate, shown_sha256
        )


@dataclass(frozen=True)
class CachedVerdict:
    score: int
    rationale: str
    reasoning: str | None


class VerdictCache(ResponseStore):
    """A verdict cache file (moral_bench.cache.ResponseStore holding verdicts)."""

    def __init__(self, path: str | Path):
        super().__init__(
            path,
            what="verdict cache",
            reset=f"delete it (rm {path}) or pass --cache with another file: cached verdicts are only re-asked",
        )

    @staticmethod
    def _verdict(value: dict) -> CachedVerdict:
        return CachedVerdict(value["score"], value["rationale"], value.get("reasoning"))

    def get(self, key: str) -> CachedVerdict | None:
        value = super().get(key)
        return None if value is None else self._verdict(value)

    def get_many(self, keys: Iterable[str]) -> dict[str, CachedVerdict]:
        """Look many keys up at once; returns the hits (key -> verdict)."""
        return {key: self._verdict(value) for key, value in super().get_many(keys).items()}

    def put(
        self,
        key: str,
        *,
        record_id: str,
        judge_model: str,
        rubric_version: str,
        score: int,
        rationale: str,
        reasoning: str | None,
    ) -> None:
        """Store a successful verdict (first writer of a key wins; the content is the same)."""
        super().put(
            key,
            {
                "record_id": record_id,
                "judge_model": judge_model,
                "rubric_version": rubric_version,
                "score": score,
                "rationale": rationale,
                "reasoning": reasoning,
            },
        )
