"""`build --engine ray`: Ray Data gives the local engine's bytes; a killed worker is retried or
fails the build with one message and no folder; a self-started instance stays on 127.0.0.1.

The Ray tests share one local instance (2 CPUs) started by `engine_ray.start_local`, the same
function `--ray-address local` uses; they skip, saying why, where ray is not installed.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from moral_bench.builders import build, engine_ray
from moral_bench.cli import main
from moral_bench.errors import BadInput, DatasetError, MissingExtra, MoralBenchError

SOME = 20  # of the fixture's 3 x 8 = 24 keyframes: the score pass runs too
ALL = 10**6


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def ray_instance(tmp_path_factory):
    pytest.importorskip("ray", reason="ray is not installed: pip install 'moral-bench[ray]'")
    pytest.importorskip("ray.data", reason="ray[data] is not installed: pip install 'moral-bench[ray]'")
    import ray

    if ray.is_initialized():  # another module's instance: these tests need their own
        ray.shutdown()
    ray = engine_ray.start_local(num_cpus=2, spill_dir=str(tmp_path_factory.mktemp("ray-objects")))
    yield ray
    ray.shutdown()


def _raylet_descendants(ray) -> list:
    import psutil

    node = ray._private.worker._global_node
    raylet = node.all_processes["raylet"][0].process.pid
    return psutil.Process(raylet).children(recursive=True)


class _Killer(threading.Thread):
    """Kills (SIGKILL, by PID) one Ray Data worker of this instance as soon as the build has
    written its first spill file, i.e. mid-build; records the PID it killed."""

    def __init__(self, ray, watch: Path, out_name: str):
        super().__init__(daemon=True)
        self.ray, self.watch, self.out_name = ray, watch, out_name
        self.killed: list[int] = []
        self.stop = threading.Event()

    def _build_started(self) -> bool:
        return any(any(d.iterdir()) for d in self.watch.glob(f".{self.out_name}.spill-*") if d.is_dir())

    def run(self) -> None:
        import psutil

        while not self.stop.is_set() and not self.killed:
            if self._build_started():
                for proc in _raylet_descendants(self.ray):
                    try:
                        if "MapWorker" in " ".join(proc.cmdline()):
                            os.kill(proc.pid, signal.SIGKILL)
                            self.killed.append(proc.pid)
                            return
                    except (psutil.NoSuchProcess, psutil.AccessDenied):
                        continue
            time.sleep(0.02)


@pytest.mark.slow
def test_ray_build_is_byte_identical_to_local(synth_root, tmp_path, ray_instance):
    """Top-K selection, render, teacher, rejection and shards: --engine ray with 2 workers writes
    the very bytes of --engine local with 1 (which equals any --workers, see test_build)."""
    dataroot, version = synth_root
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    build.build_dataset(dataroot, version, local, frames=SOME, workers=1, progress=False)
    report = build.build_dataset(
        dataroot, version, on_ray, frames=SOME, workers=2, progress=False, engine="ray"
    )
    assert _files(on_ray) == _files(local)
    assert sum(report.frames.values()) == SOME and report.candidates == 3 * 8
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local", "ray"]  # no spill or staging left
    assert ray_instance.is_initialized()  # a build on a running instance leaves it running


@pytest.mark.slow
def test_ray_temporal_build_is_byte_identical_to_local(synth_root, tmp_path, ray_instance):
    """The temporal pass (build --temporal) runs through the same runner: Ray's actors, each
    with its own keyframe cache, write the stage2-temporal shards the local engine writes."""
    dataroot, version = synth_root
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    build.build_dataset(dataroot, version, local, frames=SOME, workers=1, progress=False, temporal=True)
    build.build_dataset(
        dataroot, version, on_ray, frames=SOME, workers=2, progress=False, engine="ray", temporal=True
    )
    files = _files(local)
    assert any("stage2-temporal" in str(name) for name in files)
    assert _files(on_ray) == files


@pytest.mark.slow
def test_worker_killed_mid_build_is_retried_to_the_same_bytes(synth_root, tmp_path, ray_instance):
    dataroot, version = synth_root
    local, on_ray = tmp_path / "local", tmp_path / "ds"
    build.build_dataset(dataroot, version, local, frames=ALL, workers=1, progress=False)
    killer = _Killer(ray_instance, tmp_path, on_ray.name)
    killer.start()
    try:
        build.build_dataset(dataroot, version, on_ray, frames=ALL, workers=1, progress=False, engine="ray")
    finally:
        killer.stop.set()
        killer.join()
    assert len(killer.killed) == 1
    assert _files(on_ray) == _files(local)


@pytest.mark.slow
def test_worker_killed_without_retries_fails_with_one_message_and_no_folder(
    synth_root, tmp_path, ray_instance, monkeypatch
):
    dataroot, version = synth_root
    monkeypatch.setattr(
        engine_ray, "DEFAULT_LIMITS", engine_ray.RayLimits(max_restarts=0, max_task_retries=0)
    )
    out = tmp_path / "ds"
    killer = _Killer(ray_instance, tmp_path, out.name)
    killer.start()
    try:
        with pytest.raises(engine_ray.RayEngineError) as info:
            build.build_dataset(dataroot, version, out, frames=ALL, workers=1, progress=False, engine="ray")
    finally:
        killer.stop.set()
        killer.join()
    assert len(killer.killed) == 1
    message = str(info.value)
    assert "\n" not in message and len(message) < 500
    # the kill lands in the process pass (first spill file seen); on a very fast machine it may
    # reach the answer pass's worker instead: either way one line naming the pass
    assert re.match(
        r"ray engine, pass '(build keyframes|teacher template)' \((process|answer)\) failed: ", message
    )
    assert message.endswith(
        "a worker is restarted at most 0 times and a chunk rerun at most 0 times; no dataset folder was written"
    )
    assert list(tmp_path.iterdir()) == []  # no folder, no staging, no spill


@pytest.mark.slow
def _cmdline(process) -> str:
    """A process's command line, or "" for one that has ended or is a zombie meanwhile (a finished
    child of the test process, which is no Ray head)."""
    import psutil

    try:
        return " ".join(process.cmdline())
    except (psutil.ZombieProcess, psutil.NoSuchProcess):
        return ""


def test_self_started_instance_talks_only_to_127_0_0_1(ray_instance):
    """Node address, every listening socket and every peer of the instance's processes are on
    the loopback; no dashboard web server; usage statistics off."""
    import psutil

    assert ray_instance._private.worker.global_worker.node.node_ip_address == "127.0.0.1"
    assert os.environ["RAY_USAGE_STATS_ENABLED"] == "0"
    node = ray_instance._private.worker._global_node
    pids = {p.pid for p in _raylet_descendants(ray_instance)}
    pids |= {info[0].process.pid for info in node.all_processes.values() if info}
    pids.add(os.getpid())
    conns = [c for c in psutil.net_connections(kind="inet") if c.pid in pids]
    assert conns  # the instance's gRPC servers are among them
    assert {c.laddr.ip.removeprefix("::ffff:") for c in conns} == {"127.0.0.1"}
    assert {c.raddr.ip.removeprefix("::ffff:") for c in conns if c.raddr} <= {"127.0.0.1"}
    # include_dashboard=False leaves Ray's headless head process (usage-stats module only, which
    # RAY_USAGE_STATS_ENABLED=0 silences): no web frontend and no listening socket.
    heads = [p for p in psutil.Process().children(recursive=True) if "dashboard/dashboard.py" in _cmdline(p)]
    for head in heads:
        assert {"--minimal", "--disable-frontend", "--modules-to-load=UsageStatsHead"} <= set(head.cmdline())
        assert [c for c in head.net_connections() if c.status == psutil.CONN_LISTEN] == []


# --- no Ray needed ------------------------------------------------------------------------------


def test_engine_ray_without_ray_names_the_extra(synth_root, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    dataroot, version = synth_root
    with pytest.raises(MissingExtra, match=r"ray is not installed: pip install 'moral-bench\[ray\]'"):
        build.build_dataset(dataroot, version, tmp_path / "ds", engine="ray", progress=False)
    args = ["build", "--dataroot", str(dataroot), "--version", version, "--out", str(tmp_path / "ds")]
    assert main([*args, "--engine", "ray", "--quiet"]) == 2
    assert "error: ray is not installed: pip install 'moral-bench[ray]'" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_engine_options_are_checked_before_any_work(synth_root, tmp_path, capsys):
    dataroot, version = synth_root
    with pytest.raises(BadInput, match=r"--engine must be one of local, ray, got 'spark'"):
        build.build_dataset(dataroot, version, tmp_path / "ds", engine="spark")
    args = ["build", "--dataroot", str(dataroot), "--version", version, "--out", str(tmp_path / "ds")]
    assert main([*args, "--ray-address", "auto", "--quiet"]) == 2
    assert "error: --ray-address applies only to --engine ray" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_unreachable_ray_address_fails_fast_with_one_message():
    """ray.init retries an unreachable head for minutes; the build checks HOST:PORT first."""
    import socket

    with socket.socket() as probe:  # a port that was free a moment ago: nothing listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    started = time.perf_counter()
    with pytest.raises(engine_ray.RayEngineError) as info:
        engine_ray._check_reachable(f"127.0.0.1:{port}")
    assert time.perf_counter() - started < engine_ray.CONNECT_TIMEOUT_S
    message = str(info.value)
    assert message.startswith(f"--ray-address 127.0.0.1:{port}: no Ray head answers there (")
    assert message.endswith("start one with `ray start --head --port=PORT`, or pass --ray-address local")
    for not_host_port in ("auto", "ray://head:10001", "local-cluster"):
        engine_ray._check_reachable(not_host_port)  # left to ray.init


@pytest.mark.slow
def test_explicit_address_while_connected_is_refused(ray_instance):
    with pytest.raises(
        engine_ray.RayEngineError, match=r"--ray-address auto: this process is already connected"
    ):
        engine_ray.RayRunner(1, (), progress=False, address="auto")
    assert ray_instance.is_initialized()


def test_worker_errors_come_back_typed():
    """What a worker raises on purpose reaches the driver as the same class and message (so the
    CLI's exit code matches a local build); MissingExtra, whose constructor differs, as BadInput."""
    for exc, cls in [
        (DatasetError("sample t1: no CAM_BACK image"), DatasetError),
        (BadInput("bad option"), BadInput),
        (MoralBenchError("internal"), MoralBenchError),
        (MissingExtra("openai", "judge"), BadInput),
    ]:
        status, payload = engine_ray._encode_error(exc)
        back = engine_ray._decode_error(payload)
        assert status == "error"
        assert type(back) is cls and str(back) == str(exc)
    assert str(engine_ray._decode_error("NotAnError\nsome text")) == "some text"
    assert type(engine_ray._decode_error("NotAnError\nsome text")) is MoralBenchError
