"""Stage-2 teachers (SPEC section 7): `template` (rule-based, the default) and `openai`
(any OpenAI-compatible endpoint). `get_teacher(name, **options)` builds one; every output
is then checked by `rejection.check` before it becomes a row."""

from __future__ import annotations

from moral_bench.builders.teachers.base import Teacher
from moral_bench.errors import BadInput

TEACHERS: tuple[str, ...] = ("template", "openai")


def get_teacher(name: str, **options) -> Teacher:
    """A teacher by name. `template` takes `seed` (phrasing only); `openai` takes base_url, model,
    api_key=None, concurrency=8, timeout_s=60, max_retries=5, cache_dir=None, temperature=0.7,
    max_tokens=4096, backoff_s=1.0, max_backoff_s=30.0, progress=True (see OpenAITeacher)."""
    if name == "template":
        from moral_bench.builders.teachers.template import TemplateTeacher

        unknown = sorted(set(options) - {"seed"})
        if unknown:
            raise BadInput(f"teacher 'template' takes only the option 'seed', got {unknown}")
        return TemplateTeacher(**options)
    if name == "openai":
        from moral_bench.builders.teachers.openai_teacher import OpenAITeacher

        try:
            return OpenAITeacher.from_options(**options)
        except TypeError as exc:
            raise BadInput(f"teacher 'openai': {exc}") from exc
    raise BadInput(f"unknown teacher {name!r}: expected one of {', '.join(TEACHERS)}")
