"""``pdmp bench feasibility`` end to end, at small settings (map from a tiny net, few samples)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from pdmp.bench.feasibility import format_summary, run_feasibility
from pdmp.maps import SensingConfig, learn_scene_map
from pdmp.occupancy import OccupancyConfig, save_map
from pdmp.scenes.builtin import builtin_scene

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
TINY = OccupancyConfig(hidden=(32, 32, 32), epochs=8, device="cpu")


def _dotted(d: dict, key: str):
    for part in key.split("."):
        d = d[part]
    return d


KEYS = ("robot", "scene", "device", "prior.samples", "prior.feasible_fraction", "morphed.samples",
        "morphed.feasible_fraction", "coverage_ratio", "throughput_per_s", "map.accuracy",
        "map.occupied_recall", "map.train_seconds")


def test_cli_with_a_map_file_writes_json(tmp_path):
    torch.set_num_threads(1)
    net, meta = learn_scene_map(builtin_scene("divider", "panda"), TINY, SensingConfig(width=48, height=36),
                                progress=False)
    save_map(tmp_path / "divider.pdmpmap", net, meta)
    out = tmp_path / "res" / "feas.json"
    env = dict(os.environ, PDMP_CACHE=str(tmp_path / "cache"), OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-m", "pdmp_services.cli", "bench", "feasibility", "--robot", "panda", "--scene", "divider",
         "--samples", "300", "--references", "100", "--device", "cpu", "--map", str(tmp_path / "divider.pdmpmap"),
         "--json", str(out)],
        capture_output=True, text=True, timeout=300, cwd=REPO, env=env,
    )
    assert proc.returncode == 0, proc.stderr
    assert "coverage ratio" in proc.stdout and "throughput" in proc.stdout
    r = json.loads(out.read_text())
    for k in KEYS:
        assert _dotted(r, k) is not None, k
    assert r["robot"] == "panda" and r["scene"] == "divider" and r["device"] == "cpu"
    assert r["prior"]["samples"] == r["morphed"]["samples"] == 300
    assert r["map"]["accuracy"] == pytest.approx(meta["accuracy"])
    assert r["map"]["train_seconds"] == pytest.approx(meta["seconds"])
    # even a small map removes scene collisions: the morphed set is more often valid
    assert r["morphed"]["feasible_fraction"] > r["prior"]["feasible_fraction"]
    assert r["morphed"]["scene_collision_fraction"] < r["prior"]["scene_collision_fraction"]
    assert 0.0 < r["coverage_ratio"] < 2.0 and r["throughput_per_s"] > 0
    assert not (tmp_path / "cache").exists()  # --map: nothing learned, nothing cached


def test_library_learns_then_reuses_the_cached_map(tmp_path):
    torch.set_num_threads(1)
    kw = dict(samples=200, references=60, device="cpu", occupancy_config=TINY, cache=tmp_path)
    a = run_feasibility("jaco", "cupboard", **kw)
    assert a["map"]["cached"] is False and a["robot"] == "jaco" and a["scene"] == "cupboard"
    assert list(tmp_path.glob("*.pdmpmap"))
    b = run_feasibility("jaco", "cupboard", **kw)
    assert b["map"]["cached"] is True
    assert b["prior"]["valid"] == a["prior"]["valid"] and b["morphed"]["valid"] == a["morphed"]["valid"]
    assert "feasibility: robot jaco, scene cupboard" in format_summary(b)
