"""``bench planners --transport zenoh``: the sampler service as a separate process, its morphed batches
received over zenoh (loopback) into the bucket the planner pops; no process outlives the benchmark.

The map is an untrained-but-valid occupancy net (as in ``test_services``: morphing only needs a
valid map), published to the sampler as a MapWeights message by the feed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import psutil
import pytest
import torch
from pdmp.bench import planners as bench
from pdmp_services.bench_zenoh import ZenohSamplerFeeds

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]


def _random_net(scene, seed=0):
    from pdmp.occupancy import OccupancyNet

    torch.manual_seed(seed)
    lo, hi = scene.workspace
    return OccupancyNet(np.array(lo), np.array(hi), hidden=(16, 16))


def _alive_children() -> list[psutil.Process]:
    out = []
    for c in psutil.Process().children(recursive=True):
        try:
            if c.status() != psutil.STATUS_ZOMBIE:
                out.append(c)
        except psutil.NoSuchProcess:
            pass
    return out


def test_run_planners_over_zenoh_gets_morphed_samples_and_leaves_no_process(monkeypatch):
    from pdmp.scenes.builtin import builtin_scene

    net = _random_net(builtin_scene("cupboard", "jaco"))
    monkeypatch.setattr("pdmp.maps.learn_or_load_map", lambda sc, **kw: (net, {"cached": True}))
    before = {p.pid for p in _alive_children()}
    feeds = ZenohSamplerFeeds(startup_timeout=90.0)
    try:
        r = bench.run_planners(robot="jaco", scenes=("cupboard",), planners=("rrtc",), runs=2, budget=2.0, seed=3,
                               transport="zenoh", warmup_s=0.5, cache=False, bucket_feed=feeds)
        sampler_pid = feeds.procs.procs["sampler-cupboard"].pid
        assert sampler_pid not in before  # a separate process did the morphing
    finally:
        feeds.close()
    assert r["transport"] == "zenoh" and r["producer"] == "zenoh-sampler"
    by = {e["sampler"]: e for e in r["results"]}
    for x in by["pdmp"]["per_run"]:
        # morphed batches arrived over zenoh within the warm-up, and each run's counts are its own
        assert x["morphed"] > 0, x["bucket"]
        assert x["bucket"]["popped_morphed"] == x["morphed"]
        assert x["iterations_per_s"] > 0
    assert [x["seed"] for x in by["pdmp"]["per_run"]] == [3, 4]
    assert by["uniform"]["samples"]["morphed"] == 0
    (s,) = r["feed"]["samplers"]
    assert s["scene"] == "cupboard" and s["batches_pushed"] > 0 and s["rejected"] == {}
    assert s["pause_resume_signals"] >= 2  # paused after the warm-up and after each run at least
    assert r["feed"]["endpoint"].startswith("tcp/127.0.0.1:")
    # the sampler process was stopped and reaped
    assert not psutil.pid_exists(sampler_pid) or psutil.Process(sampler_pid).status() == psutil.STATUS_ZOMBIE
    assert {p.pid for p in _alive_children()} <= before


def test_sampler_that_cannot_start_is_reported_and_reaped(monkeypatch):
    """A sampler process that exits at once (unknown device) ends the benchmark with a PlanningError
    carrying its log, and nothing is left running."""
    from pdmp.errors import PlanningError
    from pdmp.morph import MorphConfig
    from pdmp.scenes.builtin import builtin_scene

    net = _random_net(builtin_scene("cupboard", "jaco"))
    monkeypatch.setattr("pdmp.maps.learn_or_load_map", lambda sc, **kw: (net, {"cached": True}))
    before = {p.pid for p in _alive_children()}
    with ZenohSamplerFeeds(startup_timeout=60.0) as feeds, pytest.raises(PlanningError, match="sampler process for cupboard exited"):
        bench.run_planners(robot="jaco", scenes=("cupboard",), planners=("rrtc",), runs=1, budget=0.5,
                           transport="zenoh", cache=False, bucket_feed=feeds,
                           morph_config=MorphConfig(device="nodevice"))
    assert {p.pid for p in _alive_children()} <= before


@pytest.mark.slow
def test_cli_transport_zenoh_writes_json_and_leaves_no_sampler(tmp_path):
    out = tmp_path / "z.json"
    env = dict(os.environ, PDMP_CACHE=str(tmp_path / "cache"), OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-m", "pdmp_services.cli", "bench", "planners", "--robot", "jaco", "--scenes", "cupboard",
         "--planners", "rrtc", "--runs", "1", "--budget", "2", "--warmup", "0.5", "--map-epochs", "2",
         "--transport", "zenoh", "--no-progress", "--json", str(out)],
        capture_output=True, text=True, timeout=300, cwd=REPO, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "transport zenoh" in proc.stdout and "it/s" in proc.stdout
    r = json.loads(out.read_text())
    assert r["transport"] == "zenoh"
    (pdmp_entry,) = [e for e in r["results"] if e["sampler"] == "pdmp"]
    assert pdmp_entry["per_run"][0]["morphed"] > 0
    inst = r["feed"]["samplers"][0]["instance"]
    left = [p for p in psutil.process_iter(["cmdline"]) if inst in " ".join(p.info["cmdline"] or [])]
    assert left == []


_ORPHAN_SCRIPT = """
import time
import numpy as np
import torch
from pdmp.bucket import Bucket
from pdmp.occupancy import OccupancyNet
from pdmp.robots import load_robot
from pdmp.scenes.builtin import builtin_scene
from pdmp_services.bench_zenoh import ZenohSamplerFeeds

robot, scene = load_robot("jaco"), builtin_scene("cupboard", "jaco")
torch.manual_seed(0)
lo, hi = scene.workspace
net = OccupancyNet(np.array(lo), np.array(hi), hidden=(16, 16))
feeds = ZenohSamplerFeeds(startup_timeout=90.0)
bucket = Bucket(1000, robot.space, np.random.default_rng(0))
feeds(robot, scene, net, bucket).resume()
t_end = time.monotonic() + 30.0
while len(bucket) == 0 and time.monotonic() < t_end:
    time.sleep(0.05)
print(feeds.procs.procs["sampler-cupboard"].pid, len(bucket) > 0, flush=True)
time.sleep(600)
"""


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_sampler_stops_by_itself_when_the_benchmark_is_killed():
    """SIGKILL leaves no ``finally`` to run: the sampler notices its parent is gone (``--parent-pid``)."""
    import signal
    import time

    bench_proc = subprocess.Popen([sys.executable, "-c", _ORPHAN_SCRIPT], stdout=subprocess.PIPE, text=True,
                                  cwd=REPO, env=dict(os.environ, OMP_NUM_THREADS="1"))
    sampler_pid = None
    try:
        line = bench_proc.stdout.readline().split()
        assert len(line) == 2, f"the benchmark stand-in failed (rc {bench_proc.poll()})"
        sampler_pid, filled = int(line[0]), line[1] == "True"
        assert filled and not _gone(sampler_pid)
        bench_proc.send_signal(signal.SIGKILL)
        bench_proc.wait(10)
        t_end = time.monotonic() + 30.0
        while not _gone(sampler_pid) and time.monotonic() < t_end:
            time.sleep(0.2)
        assert _gone(sampler_pid), "the sampler outlived its killed parent"
    finally:
        if bench_proc.poll() is None:
            bench_proc.kill()
            bench_proc.wait(10)
        if sampler_pid is not None and not _gone(sampler_pid):
            os.killpg(sampler_pid, signal.SIGKILL)
