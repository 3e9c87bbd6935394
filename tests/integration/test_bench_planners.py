"""``pdmp bench planners`` and ``pdmp bench mbm`` end to end, at tiny settings (small maps, 1 s budgets)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
ENTRY_KEYS = ("runs", "successes", "success_rate", "time_to_solution", "samples", "feasible_fraction")


def _cli(args: list[str], tmp_path: Path, timeout: int = 420) -> subprocess.CompletedProcess:
    env = dict(os.environ, PDMP_CACHE=str(tmp_path / "cache"), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "pdmp_services.cli", "bench", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, env=env)


def test_planners_cli_writes_json_tables_and_plots(tmp_path):
    out, rep = tmp_path / "res" / "p.json", tmp_path / "rep"
    proc = _cli(["planners", "--robot", "jaco", "--scenes", "divider", "--planners", "rrtc,prmstar", "--runs", "2",
                 "--budget", "1", "--seed", "5", "--map-epochs", "2", "--defensive", "0.5,1,0.5", "--json", str(out),
                 "--report", str(rep)],
                tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "all targets met" in proc.stdout
    assert "run" in proc.stderr  # the tqdm progress bar goes to stderr
    r = json.loads(out.read_text())
    assert r["machine"]["gpu"] and r["machine"]["cores"] >= 1 and "bench planners" in r["command"]
    assert r["runs"] == 2 and r["transport"] == "inproc"
    assert r["defensive"] == {"start_s": 0.5, "ramp_s": 1.0, "max_share": 0.5}
    combos = {(e["scene"], e["planner"], e["sampler"]) for e in r["results"]}
    assert combos == {("divider", p, s) for p in ("rrtc", "prmstar") for s in ("uniform", "pdmp")}
    for e in r["results"]:
        for k in ENTRY_KEYS:
            assert k in e, k
        assert e["runs"] == 2 and 0 <= e["successes"] <= 2
        assert e["success_rate"] == pytest.approx(e["successes"] / 2)
        assert [x["seed"] for x in e["per_run"]] == [5, 6]
        s = e["samples"]
        assert s["total"] == pytest.approx(s["morphed"] + s["prior"]) and s["total"] > 0
        if e["sampler"] == "uniform":
            assert s["morphed"] == 0
        for x in e["per_run"]:  # a run's time to solution exists exactly when it solved, within the budget
            t = x["time_to_solution"]
            # (OMPL's includes its set-up and dense re-check, which a loaded machine stretches past the budget)
            assert (t is not None and 0 < t <= 1.0 + 5.0) if x["solved"] else t is None
    # PDMP runs drew from the bucket (its counters match the planner's); how many of those were
    # morphed within a 1 s budget depends on the machine's load, so it is not asserted
    for e in r["results"]:
        if e["sampler"] == "pdmp":
            for x in e["per_run"]:
                assert x["bucket"] is not None
                assert x["bucket"]["popped_morphed"] >= x["morphed"]
    text = (rep / "report.md").read_text()
    assert "Table 1" in text and "Table 2" in text and "PDMP-RRT-Connect" in text
    assert "defensive mixture: the prior's share grows from 0.5 s over 1 s to 0.5" in text
    for png in ("success_rate.png", "pct_morphed.png"):
        assert (rep / png).read_bytes()[:4] == b"\x89PNG"


def test_planners_cli_rejects_unknown_planner(tmp_path):
    proc = _cli(["planners", "--scenes", "divider", "--planners", "rrtc,nope", "--runs", "1", "--budget", "1"],
                tmp_path, timeout=120)
    assert proc.returncode != 0 and "nope" in proc.stderr


@pytest.mark.mbm
def test_mbm_cli_uniform_and_pdmp(tmp_path, mbm_dir):
    out = tmp_path / "u.json"
    proc = _cli(["mbm", "--problems", str(mbm_dir / "box"), "--planner", "rrtc", "--sampler", "uniform",
                 "--budget", "1", "--limit", "2", "--json", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    (s,) = r["sets"]
    assert s["set"] == "box" and s["problems"] == 2 and 0 <= s["solved"] <= s["valid"] <= 2
    assert s["success_rate"] == pytest.approx(s["solved"] / s["valid"])
    assert s["map_seconds"]["median"] is None  # uniform learns no map
    for k in ("time_to_solution", "path_length"):
        assert set(s[k]) >= {"median"}
    if s["solved"]:
        assert 0 < s["time_to_solution"]["median"] <= 1.5 and s["path_length"]["median"] > 0

    out = tmp_path / "p.json"
    proc = _cli(["mbm", "--problems", str(mbm_dir / "table_pick"), "--planner", "rrtc", "--sampler", "pdmp",
                 "--budget", "1", "--limit", "2", "--map-epochs", "2", "--warmup", "0.2", "--defensive", "off",
                 "--json", str(out)], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["defensive"] == {"start_s": 1.0, "ramp_s": 2.0, "max_share": 0.0}
    (s,) = r["sets"]
    assert s["set"] == "table_pick" and s["problems"] == 2
    valid = [p for p in s["per_problem"] if p["valid"]]
    if valid:  # the map of the problem's scene was learned, its time reported apart
        assert s["map_seconds"]["median"] > 0 and not math.isnan(s["map_seconds"]["median"])
        assert all(p["map_cached"] is False for p in valid)
        # the producer was warmed before each query on that problem's map, its start-up reported
        # apart from planning; one set of workers served both problems (hot-swapped maps)
        assert all(p["producer_warm"] is True and p["producer_spawns"] == 1 for p in valid)
        assert s["producer_start_seconds"]["median"] > 0
        # the 0.2 s warm-up filled the bucket with the new map's batches before each query
        assert all(p["samples_morphed"] > 0 for p in valid if p["samples_morphed"] + p["samples_prior"])
