"""The teacher contract: a Teacher turns Stage-2 Questions into TeacherOutputs, the targets'
chains of thought; `rejection.check` judges every output, a teacher never filters its own.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from moral_bench.builders.stage2 import Question

ImageSource = Callable[["Question"], dict[str, bytes]]
"""Given a question, the encoded images the teacher may look at, by name (e.g. `bev` PNG bytes,
`cam_front` JPEG bytes), in the order they should be shown."""


@dataclass(frozen=True, slots=True)
class TeacherOutput:
    """One teacher reply: the target text; finish_reason `stop`, `length` (truncated) or `error`
    (no reply after every retry: empty text, `error` the last message); a separated reasoning
    trace or None; the teacher's name; requests made (0 for a cache hit)."""

    text: str
    finish_reason: str
    reasoning: str | None
    teacher: str
    attempts: int = 1
    error: str | None = None


@runtime_checkable
class Teacher(Protocol):
    """Writes one TeacherOutput per question, in the questions' order."""

    name: str

    def generate(
        self, questions: Sequence[Question], images: ImageSource | None = None
    ) -> list[TeacherOutput]: ...
