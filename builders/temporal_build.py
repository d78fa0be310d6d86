"""The temporal pass of `moral-bench build --temporal` (SPEC section 14): the `stage2-temporal` config.

After the single-frame passes, every keyframe with K - 1 before it in its scene (whatever
--frames kept, so consecutive decisions are all there) becomes the records of
builders/temporal_records.py: a worker reads each record's K keyframes (from a small cache, as
neighbours share them) and the scene's later keyframes up to t + H, objects only, for the
MAINTAIN outcome; draws the K images, asks the teacher and checks every answer; accepted rows
stream into the config's shards in keyframe order. The process pass gives each kept keyframe's
decision (Q5) row the same outcome (`frame_outcome`, --temporal builds only).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from moral_bench import detections, temporal
from moral_bench.builders import folder, select, source_checks, temporal_records, variants
from moral_bench.builders.teachers import rejection
from moral_bench.errors import DatasetError
from moral_bench.records import Frame
from moral_bench.spec import CAMERA_CHANNELS, OUTCOME_HORIZON_S, TEMPORAL_CONFIG, TEMPORAL_K

KEYFRAME_STEP_S = 0.5  # nuScenes keyframes come at 2 Hz: the nominal gap between the K images
FULL_CACHE = TEMPORAL_K + 1  # full keyframes a worker keeps (a record's K share K - 1 with the next)
LIGHT_CACHE = 16  # objects-only keyframes a worker keeps (the outcome's future, shared by neighbours)


def nominal_offsets(k: int = TEMPORAL_K) -> list[float]:
    """The nominal image times of a record, seconds before t: [-1.0, -0.5, 0.0] for K = 3."""
    return [-(k - 1 - i) * KEYFRAME_STEP_S for i in range(k)]


def eligible(source, k: int = TEMPORAL_K) -> list[str]:
    """Sample tokens of every keyframe with K - 1 preceding keyframes in its scene, in source order."""
    return [t for t in source.sample_tokens() if source.frame_index(t)[1] >= k - 1]


def record_scenes(source, k: int = TEMPORAL_K) -> dict[str, str]:
    """The scene of every eligible keyframe (`eligible`), by sample token, in source order."""
    return {t: source.frame_index(t)[0] for t in eligible(source, k)}


class FrameCache:
    """A worker's keyframes by sample token: full Frames (`full`) and objects-only ones (`light`),
    each in a small LRU cache, with each scene's tokens in keyframe order."""

    def __init__(self, source):
        self.source = source
        self._scenes: dict[str, list[str]] | None = None
        self._full: OrderedDict[str, Frame] = OrderedDict()
        self._light: OrderedDict[str, Frame] = OrderedDict()

    def scene_tokens(self, scene: str) -> list[str]:
        if self._scenes is None:
            self._scenes = {}
            for t in self.source.sample_tokens():
                self._scenes.setdefault(self.source.frame_index(t)[0], []).append(t)
        return self._scenes[scene]

    def _cached(self, cache: OrderedDict, size: int, token: str, sensors: bool) -> Frame:
        if token in cache:
            cache.move_to_end(token)
            return cache[token]
        frame = self.source.frame(token, sensors=sensors)
        cache[token] = frame
        if len(cache) > size:
            cache.popitem(last=False)
        return frame

    def full(self, token: str) -> Frame:
        return self._cached(self._full, FULL_CACHE, token, True)

    def light(self, token: str) -> Frame:
        if token in self._full:  # a full frame has every object a light one has
            return self._full[token]
        return self._cached(self._light, LIGHT_CACHE, token, False)

    def window(self, token: str, k: int = TEMPORAL_K) -> tuple[Frame, ...]:
        """The K keyframes of the record at `token`, oldest first."""
        scene, index = self.source.frame_index(token)
        tokens = self.scene_tokens(scene)[index - k + 1 : index + 1]
        return tuple(self.full(t) for t in tokens)

    def future(self, current: Frame) -> list[Frame]:
        """The scene's keyframes after `current`, objects only, up to the first at or after t + H."""
        scene, index = self.source.frame_index(current.sample_token)
        out = []
        for t in self.scene_tokens(scene)[index + 1 :]:
            frame = self.light(t)
            out.append(frame)
            if temporal.gap_s(current, frame) >= OUTCOME_HORIZON_S:
                break
        return out


def frame_outcome(cache: FrameCache, frame: Frame) -> str:
    """The MAINTAIN outcome status of a keyframe (moral_bench.temporal.outcome)."""
    return temporal.outcome(frame, cache.future(frame)).status


@dataclass(frozen=True)
class KeyframeResult:
    """One record keyframe's temporal work: per question its key (id, question_type, the action
    before confirmation, the outcome) and failed criteria, and the accepted rows with images."""

    keys: list[tuple[str, str, str | None, str | None]]
    failed: list[list[str]]
    rows: list[dict]
    endpoints: dict = field(default_factory=dict)
    variant_rows: dict[str, list[dict]] = field(default_factory=dict)  # variant config -> rows


def _inputs(worker, cache: FrameCache, token: str) -> tuple:
    """(questions, K PNGs, CAM_FRONT JPEG, the variants' inputs or None) of one record keyframe;
    ([], [], b"", None) for one whose source file fails its check under --skip-bad-frames."""
    try:
        frames = cache.window(token)
    except source_checks.SourceFileError:
        if not worker.skip_bad_frames:
            raise
        return [], [], b"", None
    current = frames[-1]
    scene, k = worker.source.frame_index(token)
    kf = temporal_records.Keyframe(frames, select.frame_id(scene, k), k, frame_outcome(cache, current))
    questions = temporal_records.temporal_questions(kf, worker.seed)
    pngs = temporal_records.sequence_images(frames)
    shown = None  # the evaluation variants' inputs (validation / test only), builders/variants.py
    if worker.variants and worker.splits[scene] in variants.VARIANT_SPLITS:
        dets = detections.detections(current)
        shown = variants.render_temporal_variants(worker.variants, frames, pngs, dets, worker.seed)
    path = current.cameras.get("CAM_FRONT")
    if path is None:
        raise DatasetError(f"sample {current.sample_token}: no CAM_FRONT image in the dataroot")
    return questions, pngs, source_checks.read_camera(path, current.sample_token, CAMERA_CHANNELS[0]), shown


def keyframe_rows(worker, cache: FrameCache, tokens: Sequence[str], require_replies) -> list[KeyframeResult]:
    """The temporal pass over a chunk of record keyframes (`Worker.temporal_rows`; `require_replies`
    fails the build on requests that got no reply)."""
    built = [_inputs(worker, cache, token) for token in tokens]
    pending = [(i, q) for i, (qs, _, _, _) in enumerate(built) for q in qs]
    images_of = {q.id: built[i] for i, q in pending}

    def images(q) -> dict[str, bytes]:  # what an endpoint teacher is shown: K BEVs, then the camera
        _, pngs, cam, _ = images_of[q.id]
        shown = {
            f"bev {temporal_records.time_label(o)}": png
            for o, png in zip(q.image_offsets_s, pngs, strict=True)
        }
        return {**shown, "cam_front": cam}

    outputs = worker.teacher.generate([q for _, q in pending], images) if pending else []
    require_replies(outputs)
    results = [KeyframeResult([], [], []) for _ in built]
    for (i, q), output in zip(pending, outputs, strict=True):
        failed = rejection.check(q, output)
        r = results[i]
        r.keys.append((q.id, q.question_type, q.truth_action_single, q.truth_outcome))
        r.failed.append(failed)
        if not failed:
            _, pngs, cam, shown = built[i]
            row = temporal_records.to_row(q, output.text, output.teacher)
            row.update(
                bev_sequence=[folder.image_cell(png) for png in pngs], cam_front=folder.image_cell(cam)
            )
            r.rows.append(row)
            for v in variants.temporal_variants(worker.variants) if shown is not None else ():
                clean = variants.temporal_variant_row(row, q.telemetry, shown[v.name], folder.image_cell)
                r.variant_rows.setdefault(variants.temporal_config(v), []).append(clean)
    return results


# --- the pass (main process) -----------------------------------------------------------------------


@dataclass
class TemporalBuilt:
    """The temporal pass's record keyframes and rule-vs-outcome agreement (over the T3 records)
    per split; its rows and bytes are the build's stats."""

    keyframes: dict[str, int] = field(default_factory=dict)
    agreement: dict[str, dict] = field(default_factory=dict)

    def manifest_block(self) -> dict:
        """The manifest's `temporal` block (moral_bench.manifest.ManifestTemporal's fields)."""
        return {
            "config": TEMPORAL_CONFIG,
            "k": TEMPORAL_K,
            "offsets_s": nominal_offsets(),
            "outcome_horizon_s": OUTCOME_HORIZON_S,
            "keyframes": dict(self.keyframes),
            "agreement": dict(self.agreement),
        }


def run(
    runner, root: Path, scene_of: Mapping[str, str], splits: Mapping[str, str], built, sum_endpoints
) -> TemporalBuilt:
    """The temporal pass over the record keyframes (`scene_of`: token -> scene, in source order):
    rows streamed into `root`, rejections, rows, bytes and endpoint counters added to `built`'s
    report and stats (`built`: build._Built; `sum_endpoints`: build._sum_endpoints)."""
    out, endpoints = TemporalBuilt(), []
    shown = variants.temporal_variants(variants.parse_variants(tuple(built.init.variant_names)))
    stats = built.stats  # the configs beside the single-frame ones, for the card and manifest
    for split in select.SPLITS:
        writer = folder.ShardWriter(root, TEMPORAL_CONFIG, split)
        writers = {TEMPORAL_CONFIG: writer}
        if split in variants.VARIANT_SPLITS:  # and the variant configs' writers
            writers.update(
                (c, folder.ShardWriter(root, c, split)) for c in map(variants.temporal_config, shown)
            )
        pairs = []
        tokens = [t for t, scene in scene_of.items() if splits[scene] == split]
        for r in runner.imap("temporal_rows", tokens, f"temporal {split}"):
            for (qid, qt, single, status), failed in zip(r.keys, r.failed, strict=True):
                built.report.add(_Key(qid, qt), failed)
                if status is not None:
                    pairs.append((single, status))
            for row in r.rows:
                writer.write(row)
            for config, rows in r.variant_rows.items():
                for row in rows:
                    writers[config].write(row)
            endpoints.append(r.endpoints)
        variants.close_writers(writers, split, stats.rows, stats.num_bytes)
        out.keyframes[split] = len(pairs)
        out.agreement[split] = temporal.rule_outcome_agreement(pairs)
    stats.teacher_endpoints = sum_endpoints([stats.teacher_endpoints or {}, *endpoints])
    return out


@dataclass(frozen=True)
class _Key:
    id: str
    question_type: str
