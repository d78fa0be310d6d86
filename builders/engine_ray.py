"""The build's per-frame passes on Ray Data (`build --engine ray`).

`RayRunner` is the second implementation of the seam `builders.worker.Runner`; each call is one
Ray Data pipeline:

    from_items(chunks, one block per chunk)
      -> map_batches(_FrameActor, ActorPoolStrategy(size=workers), batch_size=1)
      -> iter_rows() on the driver, sorted on the chunk's stable index

`_FrameActor` starts with the very function the local process pool uses (`worker.init_worker`)
and the chunks are the local engine's, every result put back in chunk order: a ray build is
byte-identical to a local one, for any number of workers.

Memory: the driver holds no image (spill files, as in the local engine); on a cluster the spill
folder (beside `--out`) and the dataroot must be on storage every node sees (docs/scale.md).

Faults: a worker that dies (killed, out of memory) is restarted by Ray up to `max_restarts` times
and its chunks are rerun (`max_task_retries`); every pass is idempotent (a chunk's spill files are
rewritten whole), so a retried build gives the same bytes. Past the retries the pass raises one
`RayEngineError`; build.py then removes its staging folder, so no half folder is left.

Privacy: every Ray instance this module starts itself is bound to 127.0.0.1 with the dashboard
and usage statistics off, `num_cpus=workers`, a bounded object store and spilling folder.
"""

from __future__ import annotations

import logging
import os
import pickle
import shutil
import socket
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from tqdm import tqdm

from moral_bench import errors
from moral_bench.builders import worker
from moral_bench.errors import MissingExtra, MoralBenchError

EXTRA = "ray"
LOCAL = "local"  # --ray-address value (and the default) that starts a private local instance
# Environment every self-started instance needs BEFORE `import ray`: usage statistics off, and
# Ray's "cluster mode" off. With cluster mode on (Ray's default on Linux), Ray rewrites a node
# address of 127.0.0.1 into the machine's routable address (services.resolve_ip_for_localhost) and
# its processes then talk to each other over it; off, every socket stays on 127.0.0.1.
_LOCAL_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
LOCALHOST = "127.0.0.1"
CONNECT_TIMEOUT_S = 5.0  # for --ray-address HOST:PORT to accept a TCP connection
REASON_CHARS = 240  # of Ray's error text kept in RayEngineError's one line


class RayEngineError(MoralBenchError):
    """A pass on Ray failed for a reason not the user's input (workers died past their retries)."""


@dataclass(frozen=True)
class RayLimits:
    """Resource bounds of a self-started Ray instance and of every pipeline."""

    object_store_bytes: int = 256 * 2**20  # plasma store (Ray's minimum: 75 MiB); the rest spills
    disk_fraction: float = 0.9  # Ray stops spilling once the spill disk is this full
    # a dead worker is restarted, and its chunk rerun, at most this often (Ray Data's default is
    # forever, which turns a worker that always dies into a hang)
    max_restarts: int = 3
    max_task_retries: int = 3


def require_ray():
    """Import ray (with Ray Data) or raise MissingExtra naming the `ray` extra."""
    try:
        import ray
        import ray.data  # noqa: F401  (ray without the [data] extra lacks pandas/pyarrow pieces)
    except ImportError as exc:
        raise MissingExtra("ray", EXTRA) from exc
    return ray


DEFAULT_LIMITS = RayLimits()


def start_local(num_cpus: int, spill_dir: str | None = None, limits: RayLimits | None = None):
    """Start a private Ray instance on this machine (127.0.0.1 only, no dashboard, no usage
    statistics) spilling into `spill_dir` (a new temporary folder when None, left to the caller);
    returns the `ray` module. RayEngineError when Ray, imported before with cluster mode on,
    still binds the machine's address (it is shut down again)."""
    limits = limits or DEFAULT_LIMITS
    os.environ.update(_LOCAL_ENV)
    ray = require_ray()
    # When ray was imported before the variables above were set, its constant already says
    # "cluster mode"; the driver reads it at call time, the raylet and workers from the env.
    import ray._private.ray_constants as ray_constants

    ray_constants.ENABLE_RAY_CLUSTER = False
    spill_dir = spill_dir or tempfile.mkdtemp(prefix="moral-bench-ray-spill-")
    ray.init(
        num_cpus=num_cpus,
        _node_ip_address=LOCALHOST,
        include_dashboard=False,
        object_store_memory=limits.object_store_bytes,
        log_to_driver=False,
        logging_level=logging.WARNING,
        object_spilling_directory=spill_dir,
        _system_config={"local_fs_capacity_threshold": limits.disk_fraction},
    )
    address = ray._private.worker.global_worker.node.node_ip_address
    if address != LOCALHOST:
        ray.shutdown()
        raise RayEngineError(
            f"the local Ray instance bound {address}, not {LOCALHOST}; start the build in a fresh "
            "process (ray was imported before moral-bench could set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0)"
        )
    return ray


# --- the actor (runs in Ray worker processes) -------------------------------------------------


def _encode_error(exc: MoralBenchError) -> tuple[str, str]:
    return ("error", f"{type(exc).__name__}\n{exc}")


def _decode_error(payload: str) -> MoralBenchError:
    """The driver-side copy of an error a worker raised on purpose (MissingExtra as BadInput), so the
    CLI prints the same message with the same exit code as a local build."""
    name, message = payload.split("\n", 1)
    cls = getattr(errors, name, None)
    if not (isinstance(cls, type) and issubclass(cls, MoralBenchError)) or cls is MissingExtra:
        cls = errors.BadInput if name == "MissingExtra" else MoralBenchError
    return cls(message)


class _FrameActor:
    """One Ray Data actor: `worker.init_worker(init)` once, then one `Worker` method per chunk.
    Rows out hold pickled ("ok", results) or ("error", "Class\\nmessage"): errors the project raises
    on purpose travel as data, so the driver re-raises them typed; anything else is Ray's to report."""

    def __init__(self, method: str, init: worker.WorkerInit):
        self._method = method
        worker.init_worker(init)

    def __call__(self, batch: dict) -> dict:
        import numpy as np

        out = []
        for chunk in batch["chunk"]:
            try:
                result = ("ok", worker.call(self._method, pickle.loads(chunk)))
            except MoralBenchError as exc:
                result = _encode_error(exc)
            out.append(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
        return {"index": np.asarray(batch["index"]), "out": np.array(out, dtype=object)}


# --- the runner (driver) ----------------------------------------------------------------------


class RayRunner(worker.Runner):
    """`LocalRunner`'s twin on Ray Data: `workers` actors per pass (one CPU each).

    address: None = the instance this process is already connected to, else as "local"; "local" =
    a private local instance stopped by close(); "auto", "HOST:PORT" or "ray://HOST:PORT" = that
    cluster. An explicit address while this process is already connected raises RayEngineError.
    """

    def __init__(
        self, workers: int, init: worker.WorkerInit | None, progress: bool, address: str | None = None
    ):
        self.workers = workers
        self.init = init
        self.progress = progress
        self.limits = DEFAULT_LIMITS
        ray = require_ray()
        self._owned = not ray.is_initialized()
        if not self._owned and address is not None:
            raise RayEngineError(
                f"--ray-address {address}: this process is already connected to Ray; leave the "
                "option out to build on that instance, or call ray.shutdown() first"
            )
        self._tmp_spill = None
        if self._owned:
            if address in (None, LOCAL):
                self._tmp_spill = tempfile.mkdtemp(prefix="moral-bench-ray-objects-")
                ray = start_local(workers, self._tmp_spill, self.limits)
            else:
                _check_reachable(address)
                os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
                try:
                    ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
                except (ConnectionError, ValueError, RuntimeError) as exc:
                    raise RayEngineError(f"--ray-address {address}: cannot connect to Ray ({exc})") from exc
        quiet_ray_logs()
        self._ray = ray

    def imap(self, method: str, items: Sequence, desc: str) -> Iterator:
        """A chunk that arrives early waits for the ones before it. Raises the worker's
        MoralBenchError as is, RayEngineError for Ray's failures."""
        chunks = worker.chunks_of(items)
        if not chunks:
            return
        ds = self._pipeline(method, chunks)
        early: dict[int, list] = {}
        following = 0  # the index of the next chunk to yield
        try:
            with tqdm(total=len(items), desc=desc, unit="frame", disable=not self.progress) as bar:
                for row in ds.iter_rows():
                    index = int(row["index"])
                    status, value = pickle.loads(row["out"])
                    if status == "error":
                        raise _decode_error(value)
                    early[index] = value
                    bar.update(len(chunks[index]))
                    while following in early:
                        yield from early.pop(following)
                        following += 1
        except self._ray.exceptions.RayError as exc:
            raise RayEngineError(
                f"ray engine, pass {desc!r} ({method}) failed: {_reason(exc)}; a worker is restarted "
                f"at most {self.limits.max_restarts} times and a chunk rerun at most "
                f"{self.limits.max_task_retries} times; no dataset folder was written"
            ) from None
        if following != len(chunks):
            raise RayEngineError(
                f"ray engine, pass {desc!r}: {following + len(early)} of {len(chunks)} chunks came "
                "back; no dataset folder was written"
            )

    def _pipeline(self, method: str, chunks: list[list]):
        data = self._ray.data
        items = [
            {"index": i, "chunk": pickle.dumps(c, protocol=pickle.HIGHEST_PROTOCOL)}
            for i, c in enumerate(chunks)
        ]
        # One block per chunk: Ray Data hands whole blocks to an actor, so fewer blocks than chunks
        # would leave workers idle.
        ds = data.from_items(items, override_num_blocks=len(items))
        ctx = ds.context
        ctx.execution_options.preserve_order = True
        ctx.enable_progress_bars = False  # the build draws its own bar
        ctx.max_errored_blocks = 0
        with warnings.catch_warnings():
            # Ray 2.61 deprecates passing max_restarts/max_task_retries as remote args but names
            # no replacement; without them Ray Data retries a dying worker forever.
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.filterwarnings("ignore", message=".*ray_remote_args.*")
            return ds.map_batches(
                _FrameActor,
                fn_constructor_kwargs={"method": method, "init": self.init},
                batch_size=1,
                batch_format="numpy",
                compute=data.ActorPoolStrategy(size=self.workers),
                num_cpus=1,
                max_restarts=self.limits.max_restarts,
                max_task_retries=self.limits.max_task_retries,
            )

    def close(self) -> None:
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
        self._owned = False
        if self._tmp_spill is not None:
            shutil.rmtree(self._tmp_spill, ignore_errors=True)
            self._tmp_spill = None


def _check_reachable(address: str) -> None:
    """A HOST:PORT address must accept a TCP connection within CONNECT_TIMEOUT_S: ray.init would
    otherwise retry an unreachable head for minutes before failing."""
    host, sep, port = address.rpartition(":")
    if address == "auto" or "://" in address or not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise RayEngineError(
            f"--ray-address {address}: no Ray head answers there ({exc}); start one with "
            "`ray start --head --port=PORT`, or pass --ray-address local"
        ) from None


def _reason(exc: BaseException) -> str:
    """Ray's error in one line: its last non-empty line (the exception Ray re-raised), without
    the driver-side traceback Ray prepends."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    reason = lines[-1] if lines else type(exc).__name__
    # Ray appends a paragraph of troubleshooting hints; its first sentences say what happened.
    return reason if len(reason) <= REASON_CHARS else reason[: REASON_CHARS - 3].rstrip() + "..."


def quiet_ray_logs() -> None:
    """Ray Data logs every pipeline's plan at INFO; a build prints only its own progress."""
    for name in ("ray", "ray.data"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # ...and warns once that its own bars are off, which the build turned off on purpose.
    logging.getLogger("ray.data._internal.progress").setLevel(logging.ERROR)
