"""Verdict cache: the one response cache (moral_bench/cache.py: SQLite in WAL mode, keyed by
content) holding the judge's verdicts (SPEC section 11).

key = sha256 of the four parts (judge model id, rubric version, record id, candidate output),
each written as `<length in characters>:<text>` (moral_bench.cache.content_key). Only
successful verdicts are stored; judge errors never are. A corrupt file raises CorruptCache
(exit 2) naming it and how to reset it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from moral_bench.cache import CorruptCache, ResponseStore, content_key

__all__ = ["CachedVerdict", "CorruptCache", "VerdictCache", "cache_key"]


def cache_key(judge_model: str, rubric_version: str, record_id: str, candidate: str) -> str:
    """sha256 hex of the verdict's content identity."""
    return content_key(judge_model, rubric_version, record_id, candidate)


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
