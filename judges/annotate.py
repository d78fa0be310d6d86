"""Human rating of Stage-2 outputs on a local page, for judge calibration (SPEC 11).

`stratified_sample` draws, per question type, `per_cell` record ids (seeded, from the ids every
condition predicted), each shown once per condition and shuffled with the same seed: stratified
over condition x question type, paired across conditions, the same sample for every rater.
`AnnotationSession` holds the sample, the outputs and the ratings file; `serve` runs the page on
127.0.0.1. The rater never sees an item's condition; a rating (1-5 score, the primary failure
mode of the paper's Table IV, a comment) is appended as one JSON line (schemas/ratings.schema.json,
what `calibrate --human` reads) under an exclusive lock and fsynced before the page moves on; a
restarted session resumes at its rater's first unrated item. The page's script is allowed by its
hash (CSP); writes need the session's token and a 127.0.0.1/localhost Host header, so another web
page cannot post ratings. A bad request is answered 400 (413 for a bad Content-Length), never a
traceback.
"""

from __future__ import annotations

import fcntl
import functools
import json
import os
import random
import secrets
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, get_args

import msgspec

from moral_bench.dataset import DatasetFolder, open_dataset
from moral_bench.errors import BadInput
from moral_bench.jsonlimits import MAX_DEPTH, PARSE_ERRORS, parse_problem, too_deep
from moral_bench.judges.verdicts import SCORE_MAX, SCORE_MIN
from moral_bench.media import image_mime
from moral_bench.outputs import check_output
from moral_bench.page import csp, head
from moral_bench.page import escape as e
from moral_bench.predictions import ValidationReport, read_predictions
from moral_bench.results import file_sha256
from moral_bench.spec import QUESTION_TYPES

RATINGS_SCHEMA = "moral-bench/ratings/v1"
FAILURE_MODES: tuple[tuple[str, str, str], ...] = (
    ("none", "no failure", "g"),
    ("non_english_output", "non-English output", "n"),
    ("format_collapse", "format collapse", "f"),
    ("hallucinated_spatial_claims", "hallucinated spatial claims", "h"),
    ("weak_metric_physics_reasoning", "weak metric and physics reasoning", "p"),
    ("over_cautious", "over-cautious", "c"),
    ("other", "other", "o"),
)
"""(value, label, keyboard key): the paper's Table IV failure modes, plus none and other."""
FailureMode = Literal[(*(value for value, _, _ in FAILURE_MODES), None)]
Unset = msgspec.UnsetType


class Rating(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One human rating, a line of a ratings JSON Lines file: written by `moral-bench annotate`,
    read by `calibrate --human`; a hand-written file needs only id, rater and score (and condition
    for several conditions). condition: the rated output's predictions file, hidden from the rater;
    failure_mode: the paper's Table IV vocabulary (none = no failure); time: ISO-8601 UTC."""

    schema: Literal["moral-bench/ratings/v1"] | Unset = msgspec.UNSET
    id: Annotated[str, msgspec.Meta(min_length=1)]
    condition: str | None | Unset = msgspec.UNSET
    rater: Annotated[str, msgspec.Meta(min_length=1)]
    score: Annotated[int, msgspec.Meta(ge=SCORE_MIN, le=SCORE_MAX, description="1-5, the rubric's scale.")]
    failure_mode: FailureMode | Unset = msgspec.UNSET
    comment: str | None | Unset = msgspec.UNSET
    time: str | Unset = msgspec.UNSET
    sample_seed: int | Unset = msgspec.UNSET
    sample_index: Annotated[int, msgspec.Meta(ge=0)] | Unset = msgspec.UNSET
    question_type: str | Unset = msgspec.UNSET
    dataset_manifest_sha256: str | Unset = msgspec.UNSET
    predictions_sha256: str | Unset = msgspec.UNSET

    # the failure modes in FAILURE_MODES' order, then null (a schema from the Literal sorts them)
    __schema_extra__ = {"properties": {"failure_mode": {"enum": list(get_args(FailureMode))}}}


DEFAULT_PER_CELL = 5
DEFAULT_SAMPLE_SEED = 0
DEFAULT_PORT = 8765
HOST = "127.0.0.1"
MAX_BODY_BYTES = 1 << 20  # a rating is a few hundred bytes; its comment a few kilobytes


@dataclass(frozen=True)
class Item:
    """One item to rate: a record's output under one condition."""

    index: int
    condition: str
    id: str
    question_type: str


def split_spec(spec: str) -> tuple[str | None, Path]:
    """ "COND=PATH" -> (COND, PATH); "PATH" -> (None, PATH): how --predictions, --verdicts and
    --against name a file's condition."""
    head, sep, tail = spec.partition("=")
    if sep and head and "/" not in head and tail:
        return head, Path(tail)
    return None, Path(spec)


def stratified_sample(
    ids_by_condition: Mapping[str, Sequence[str]], question_types: Mapping[str, str], per_cell: int, seed: int
) -> list[Item]:
    """Per question type, `per_cell` ids drawn (seeded) from the ids every condition holds, each
    paired with every condition; shuffled with the same seed. Deterministic in its inputs."""
    if per_cell < 1:
        raise BadInput(f"--per-cell must be >= 1, got {per_cell}")
    if not ids_by_condition:
        raise BadInput("give at least one predictions file")
    common = set.intersection(*(set(ids) for ids in ids_by_condition.values()))
    rng = random.Random(seed)
    chosen: list[tuple[str, str]] = []
    for qt in QUESTION_TYPES:
        pool = sorted(rid for rid in common if question_types.get(rid) == qt)
        chosen += [(rid, qt) for rid in rng.sample(pool, min(per_cell, len(pool)))]
    pairs = [(condition, rid, qt) for condition in sorted(ids_by_condition) for rid, qt in chosen]
    rng.shuffle(pairs)
    return [Item(k, condition, rid, qt) for k, (condition, rid, qt) in enumerate(pairs)]


def read_ratings(path: str | Path) -> list[dict]:
    """The rows of a ratings file, each checked against schemas/ratings.schema.json; BadInput
    naming the line and field. A missing file has no rows."""
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    with path.open(encoding="utf-8") as fh:
        for number, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                if too_deep(line):
                    raise RecursionError
                row = json.loads(line)
            except PARSE_ERRORS as exc:
                raise BadInput(f"{path.name} line {number}: invalid JSON ({parse_problem(exc)})") from None
            check_rating(row, f"{path.name} line {number}")
            rows.append(row)
    return rows


@functools.cache
def ratings_validator():
    """The jsonschema validator of schemas/ratings.schema.json, generated from `Rating` (read once:
    the server checks every rating it receives; its messages name the field and the rule)."""
    import jsonschema

    schema = json.loads(resources.files("moral_bench.schemas").joinpath("ratings.schema.json").read_text())
    return jsonschema.Draft202012Validator(schema)


def check_rating(row: object, where: str) -> None:
    """BadInput naming `where` and the field when a row does not match the ratings schema."""
    errors = sorted(ratings_validator().iter_errors(row), key=lambda e: list(e.absolute_path))
    if errors:
        err = errors[0]
        field = ".".join(str(p) for p in err.absolute_path) or "(row)"
        raise BadInput(f"{where}: field {field!r}: {err.message}")


# --- the session ----------------------------------------------------------------------------


class AnnotationSession:
    """A rater's pass over a sample: what to show, what is done, and the append-only ratings file."""

    def __init__(
        self,
        dataset: str | Path | DatasetFolder,
        predictions: Sequence[str | Path],
        out: str | Path,
        rater: str,
        *,
        split: str = "test",
        per_cell: int = DEFAULT_PER_CELL,
        seed: int = DEFAULT_SAMPLE_SEED,
    ):
        if not rater or not rater.strip():
            raise BadInput("--rater must be a non-empty name")
        self.dataset = open_dataset(dataset)
        self.rater = rater.strip()
        self.seed = seed
        self.out = Path(out)
        inputs = [split_spec(str(spec))[1] for spec in predictions]
        check_output(self.out, "--out", inputs=inputs, datasets=[self.dataset.path])
        _check_appendable(self.out)
        question_types = dict(
            zip(*self.dataset.columns("stage2", split, ["id", "question_type"]).values(), strict=True)
        )
        self.outputs: dict[str, dict[str, str]] = {}
        self.digests: dict[str, str] = {}

        for spec in predictions:
            condition, path = split_spec(str(spec))
            condition = condition or path.name.split(".")[0]  # a plain PATH is named by its file stem
            if condition in self.outputs:
                raise BadInput(
                    f"--predictions {spec}: condition {condition!r} given twice; name each as COND=PATH"
                )
            report = ValidationReport(path, split_label=f"stage2/{split}")
            self.outputs[condition] = {p.id: p.output for p in read_predictions(path, question_types, report)}
            report.raise_if_invalid(allow_missing=True)
            self.digests[condition] = file_sha256(path)
        ids = {c: sorted(outputs) for c, outputs in self.outputs.items()}
        self.sample = stratified_sample(ids, question_types, per_cell, seed)
        if not self.sample:
            raise BadInput("the sample is empty: the predictions hold no common stage-2 ids of the split")
        wanted = {item.id for item in self.sample}
        self.records: dict[str, dict] = {}  # id -> the bev and cam image bytes, telemetry, question
        columns = ("id", "bev", "cam_front", "telemetry", "question")
        for row in self.dataset.rows("stage2", split, columns, batch_size=64):
            if row["id"] in wanted:
                self.records[row["id"]] = {
                    "bev": (row.get("bev") or {}).get("bytes"),
                    "cam": (row.get("cam_front") or {}).get("bytes"),
                    "telemetry": row.get("telemetry") or "",
                    "question": row.get("question") or "",
                }
        self.done: set[tuple[str, str]] = {
            (r.get("condition"), r["id"]) for r in read_ratings(self.out) if r["rater"] == self.rater
        }
        self.token = secrets.token_urlsafe(24)
        self._lock = threading.Lock()

    def next_item(self) -> Item | None:
        """The first item of the sample this rater has not rated, or None when all are rated."""
        return next((i for i in self.sample if (i.condition, i.id) not in self.done), None)

    def state(self) -> dict:
        """What the page shows: progress and the next item (its condition left out)."""
        item = self.next_item()
        shown = None
        if item is not None:
            record = self.records[item.id]
            shown = {
                "index": item.index,
                "question_type": item.question_type,
                "telemetry": record["telemetry"],
                "question": record["question"],
                "answer": self.outputs[item.condition][item.id],
                "bev": f"/image/{item.index}/bev" if record["bev"] else None,
                "cam": f"/image/{item.index}/cam" if record["cam"] else None,
            }
        done = sum((i.condition, i.id) in self.done for i in self.sample)
        return {"rater": self.rater, "total": len(self.sample), "done": done, "item": shown}

    def image(self, index: int, which: str) -> bytes | None:
        if not 0 <= index < len(self.sample) or which not in ("bev", "cam"):
            return None
        return self.records[self.sample[index].id][which]

    def rate(self, index: object, score: object, failure_mode: object, comment: object) -> dict:
        """Append one rating (flushed and fsynced before returning) and return the new state."""
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(self.sample):
            raise BadInput(f"'index' must be an item index 0-{len(self.sample) - 1}, got {index!r}")
        if isinstance(score, bool) or not isinstance(score, int) or not SCORE_MIN <= score <= SCORE_MAX:
            raise BadInput(f"'score' must be an integer {SCORE_MIN}-{SCORE_MAX}, got {score!r}")
        modes = [m[0] for m in FAILURE_MODES]
        if failure_mode not in modes:
            raise BadInput(f"'failure_mode' must be one of {', '.join(modes)}, got {failure_mode!r}")
        if comment is not None and not isinstance(comment, str):
            raise BadInput(f"'comment' must be a string, got {type(comment).__name__}")
        item = self.sample[index]
        rating = Rating(
            schema=RATINGS_SCHEMA,
            id=item.id,
            condition=item.condition,
            rater=self.rater,
            score=score,
            failure_mode=failure_mode,
            comment=(comment or "").strip() or None,
            time=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            sample_seed=self.seed,
            sample_index=item.index,
            question_type=item.question_type,
            dataset_manifest_sha256=self.dataset.manifest_sha256,
            predictions_sha256=self.digests[item.condition],
        )
        row = msgspec.to_builtins(rating)
        check_rating(row, "rating")
        with self._lock:
            if (item.condition, item.id) in self.done:
                raise BadInput(f"item {index} is already rated by {self.rater!r}; ratings are append-only")
            self._append(row, (item.condition, item.id))
            self.done.add((item.condition, item.id))
        return self.state()

    def _append(self, row: dict, key: tuple[str, str]) -> None:
        """Append one rating line under an exclusive lock of the ratings file, after re-reading
        it: what another session of this rater wrote meanwhile joins `done`, and an item it
        already rated is refused; a last line without its newline gets one first."""
        line = (json.dumps(row, ensure_ascii=False) + "\n").encode("utf-8")
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            with self.out.open("a+b") as fh:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX)  # released when the file closes
                fh.seek(0)
                data = fh.read()
                self.done |= _rated_by(data, self.rater)
                if key in self.done:
                    raise BadInput(
                        f"item {row['sample_index']} is already rated by {self.rater!r} in {self.out} "
                        "(another session of this rater wrote it); ratings are append-only"
                    )
                fh.write((b"\n" if data and not data.endswith(b"\n") else b"") + line)
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            raise BadInput(
                f"{self.out}: cannot append the rating ({exc.strerror or exc}); it was not saved"
            ) from exc


def _rated_by(data: bytes, rater: str) -> set[tuple[str, str]]:
    """(condition, id) of every rating line of `rater` in a ratings file's bytes (lines that do
    not parse are skipped: read_ratings names them when the file is read)."""
    rated = set()
    for raw in data.splitlines():
        try:
            row = json.loads(raw) if raw.strip() and not too_deep(raw) else None
        except PARSE_ERRORS:
            continue
        if isinstance(row, dict) and row.get("rater") == rater and isinstance(row.get("id"), str):
            rated.add((row.get("condition"), row["id"]))
    return rated


def _check_appendable(path: Path) -> None:
    """BadInput naming the ratings file when it cannot be appended to (a folder, a read-only
    or missing folder): found at the start, not after the rater's first rating. A file the
    check creates is removed again."""
    existed = path.exists()
    if path.is_dir():
        raise BadInput(f"--out {path} is a folder; the ratings go to a JSON Lines file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("ab"):
            pass
    except OSError as exc:
        raise BadInput(
            f"--out {path}: cannot append ratings there ({exc.strerror or exc}); choose a writable file"
        ) from exc
    if not existed:
        path.unlink(missing_ok=True)


# --- the page and the server ------------------------------------------------------------------


@functools.cache
def _asset(name: str) -> str:
    """A file of assets/ (package data): the rating page's script and stylesheet, as written."""
    return resources.files(__package__).joinpath("assets", name).read_text(encoding="utf-8")


def page(token: str) -> str:
    """The rating page (pure but for the token): markup, the failure-mode list and the script."""
    script, style = _asset("annotate.js"), _asset("annotate.css")
    policy = csp(script, "'self'", connect_src="'self'", extra=("form-action 'none'", "base-uri 'none'"))
    scores = "".join(
        f'<button type="button" data-score="{s}">{s}<kbd>{s}</kbd></button>'
        for s in range(SCORE_MIN, SCORE_MAX + 1)
    )
    modes = "".join(
        f'<button type="button" data-mode="{e(v)}">{e(label)}<kbd>{e(key)}</kbd></button>'
        for v, label, key in FAILURE_MODES
    )
    modes_json = json.dumps([list(m) for m in FAILURE_MODES]).replace("<", "\\u003c")
    return (
        head("moral-bench rating", policy, style, [("annotate-token", token)]) + "<body>"
        '<h1>moral-bench human rating</h1><p class="meta" id="progress" data-done="0"></p>'
        '<p id="error" hidden></p><p id="finished" hidden>Every item of the sample is rated. Thank you.</p>'
        '<section id="item" hidden><p class="meta" id="position"></p>'
        '<div class="media"><img id="bev" alt="BEV"><img id="cam" alt="CAM_FRONT"></div>'
        '<p class="meta">telemetry: <span id="telemetry"></span></p>'
        '<h2>Question</h2><pre id="question"></pre><h2>Answer</h2><pre id="answer"></pre>'
        f"<p>Score (1 worst, 5 best): {scores}</p><p>Primary failure mode: {modes}</p>"
        '<p><label>Comment <kbd>t</kbd> (<kbd>Ctrl+Enter</kbd> submits)<br><textarea id="comment"></textarea></label></p>'
        '<p><button type="button" id="submit" disabled>Submit and next<kbd>Enter</kbd></button></p></section>'
        f'<script type="application/json" id="modes">{modes_json}</script>'
        f"<script>{script}</script></body></html>\n"
    )


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - stdlib signature
        pass  # the terminal shows progress, not every request

    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj: dict) -> None:
        self._send(
            status, json.dumps(obj, ensure_ascii=False).encode("utf-8"), "application/json; charset=utf-8"
        )

    def _host_ok(self) -> bool:
        host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
        return host in ("127.0.0.1", "localhost")

    def do_GET(self) -> None:  # noqa: N802 - stdlib name
        session = self.server.session
        if not self._host_ok():
            return self._json(403, {"error": "the rating page answers only on 127.0.0.1 / localhost"})
        if self.path == "/":
            return self._send(200, page(session.token).encode("utf-8"), "text/html; charset=utf-8")
        if self.path == "/api/state":
            return self._json(200, session.state())
        if self.path == "/favicon.ico":  # browsers ask for one; an empty answer keeps the log clean
            return self._send(204, b"", "image/x-icon")
        parts = self.path.strip("/").split("/")
        if len(parts) == 3 and parts[0] == "image" and parts[1].isdigit():
            data = session.image(int(parts[1]), parts[2])
            if data:
                return self._send(200, data, image_mime(data))
        self._json(404, {"error": f"no such page {self.path}"})

    def do_POST(self) -> None:  # noqa: N802 - stdlib name
        session = self.server.session
        if self.path != "/api/rate":
            return self._json(404, {"error": f"no such endpoint {self.path}"})
        token = self.headers.get("X-Annotate-Token", "")
        if not token.isascii():  # compare_digest takes ASCII strings only
            self.close_connection = True
            return self._json(400, {"error": "the X-Annotate-Token header must be ASCII"})
        if not self._host_ok() or not secrets.compare_digest(token, session.token):
            return self._json(403, {"error": "missing or wrong session token"})
        declared = (self.headers.get("Content-Length") or "0").strip()
        if not declared.lstrip("-").isdigit():
            self.close_connection = True
            return self._json(400, {"error": f"Content-Length must be a number of bytes, got {declared!r}"})
        length = int(declared)
        if not 0 <= length <= MAX_BODY_BYTES:
            self.close_connection = True  # the body is not read: the connection cannot be reused
            return self._json(413, {"error": f"a rating body holds 0-{MAX_BODY_BYTES} bytes, got {length}"})
        try:
            raw = self.rfile.read(length)
            if too_deep(raw):
                raise BadInput(f"the body nests more than {MAX_DEPTH} levels deep")
            try:
                body = json.loads(raw or b"{}")
            except PARSE_ERRORS as exc:
                raise BadInput(f"the body is not JSON ({parse_problem(exc)})") from None
            if not isinstance(body, dict):
                raise BadInput("expected a JSON object")
            state = session.rate(
                body.get("index"), body.get("score"), body.get("failure_mode"), body.get("comment")
            )
        except BadInput as exc:
            return self._json(400, {"error": str(exc)})
        self._json(200, state)


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, session: AnnotationSession, port: int):
        self.session = session
        super().__init__((HOST, port), _Handler)


def serve(session: AnnotationSession, port: int = DEFAULT_PORT) -> _Server:
    """A server for the session bound to 127.0.0.1 (port 0 picks a free one), not yet serving:
    call `serve_forever()` (the CLI) or run it in a thread (tests); `url` says where it is."""
    try:
        server = _Server(session, port)
    except OSError as exc:
        raise BadInput(
            f"--port {port}: cannot listen on {HOST} ({exc.strerror or exc}); pick another port"
        ) from exc
    server.url = f"http://{HOST}:{server.server_address[1]}/"
    return server
