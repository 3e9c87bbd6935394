"""``pdmp plan`` as a real process: prints the result, writes the PlanResult JSON, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PDMP = [sys.executable, "-m", "pdmp_services.cli"]


def _run(args, tmp_path, timeout=240):
    return subprocess.run(PDMP + args, cwd=tmp_path, capture_output=True, text=True, timeout=timeout)


@pytest.mark.integration
def test_plan_uniform_rrtc_writes_json(tmp_path):
    out = tmp_path / "r.json"
    p = _run(["plan", "--robot", "jaco", "--scene", "lab", "--planner", "rrtc", "--sampler", "uniform",
              "--budget", "30", "--seed", "1", "--json", str(out)], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "solved" in p.stdout and "rrtc [uniform] on jaco/lab" in p.stdout
    d = json.loads(out.read_text())
    for k in ("status", "time_to_solution", "path", "samples_morphed", "samples_prior", "checks", "cost"):
        assert k in d
    assert d["status"] == "solved" and len(d["path"]) >= 2 and len(d["path"][0]) == 6
    assert d["samples_morphed"] == 0 and d["samples_prior"] > 0 and d["checks"] > 0


@pytest.mark.integration
def test_plan_ompl_and_simplify(tmp_path):
    out = tmp_path / "o.json"
    p = _run(["plan", "--robot", "jaco", "--scene", "lab", "--planner", "ompl-rrtc", "--sampler", "uniform",
              "--budget", "30", "--simplify", "--json", str(out)], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    d = json.loads(out.read_text())
    assert d["status"] == "solved" and d["planner"] == "ompl-rrtc"
    assert d["cost"] <= d["extra"]["cost_unsimplified"] + 1e-9


@pytest.mark.integration
def test_plan_bad_arguments_fail_cleanly(tmp_path):
    p = _run(["plan", "--robot", "jaco", "--scene", "nowhere", "--sampler", "uniform"], tmp_path)
    assert p.returncode == 2 and "nowhere" in p.stderr
    p = _run(["plan", "--planner", "ompl-lazyprmstar", "--sampler", "uniform"], tmp_path)
    assert p.returncode == 2 and "LazyPRMstar" in p.stderr
    p = _run(["plan", "--planner", "bogus"], tmp_path)
    assert p.returncode == 2 and "invalid choice" in p.stderr
    p = _run(["plan", "--sampler", "uniform", "--defensive", "1,2"], tmp_path)
    assert p.returncode == 2 and "START_S,RAMP_S,MAX_SHARE" in p.stderr and "Traceback" not in p.stderr
