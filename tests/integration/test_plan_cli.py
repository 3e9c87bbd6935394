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


def _main(argv, capsys) -> tuple[int, str, str]:
    """``pdmp ARGV`` in this process (a process per case would cost a torch import each): exit code,
    stdout, stderr. ``pdmp plan`` sets torch to one thread; restored, so later tests keep theirs."""
    import torch
    from pdmp_services.cli import main

    threads = torch.get_num_threads()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr()
    return code, out.out, out.err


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
    assert d["extra"]["verify_resolution"] == 0  # edges certified (pdmp.certify), the default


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
def test_plan_bad_arguments_fail_cleanly(tmp_path, capsys):
    for argv, text in ((["plan", "--robot", "jaco", "--scene", "nowhere", "--sampler", "uniform"], "nowhere"),
                       (["plan", "--planner", "ompl-lazyprmstar", "--sampler", "uniform"], "LazyPRMstar"),
                       (["plan", "--planner", "bogus"], "invalid choice"),
                       (["plan", "--sampler", "uniform", "--defensive", "1,2"], "START_S,RAMP_S,MAX_SHARE"),
                       (["plan", "--sampler", "uniform", "--verify-resolution", "-1"], "--verify-resolution")):
        code, _, err = _main(argv, capsys)
        assert code == 2 and text in err and "Traceback" not in err, err
    p = _run(["plan", "--planner", "bogus"], tmp_path)  # and as a process: the exit code a shell sees
    assert p.returncode == 2 and "invalid choice" in p.stderr


@pytest.mark.integration
def test_plan_margin_keeps_clearance_and_names_it(tmp_path, capsys):
    out = tmp_path / "m.json"
    p = _run(["plan", "--robot", "jaco", "--scene", "divider", "--planner", "rrtc", "--sampler", "uniform",
              "--budget", "30", "--seed", "1", "--margin", "0.005", "--json", str(out)], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    path = json.loads(out.read_text())["path"]
    import numpy as np
    from pdmp.collision import EXACT, CheckerConfig, CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import get_scene

    robot = load_robot("jaco")
    padded = CollisionChecker(robot, get_scene("divider", "jaco"), CheckerConfig(margin=0.005))
    # certified with the padded obstacles, as the planner re-checked it
    assert all(padded.motion_valid(a, b, resolution=EXACT) for a, b in zip(np.array(path[:-1]), np.array(path[1:]), strict=True))
    # the Jaco's divider goal sits within 1 cm of a bottle: refused, naming the pair and the margin
    code, out, _ = _main(["plan", "--robot", "jaco", "--scene", "divider", "--sampler", "uniform", "--margin", "0.01"],
                         capsys)
    assert code == 1 and "invalid_goal" in out and "0.01 m margin" in out
    code, _, err = _main(["plan", "--sampler", "uniform", "--margin", "-1"], capsys)
    assert code == 2 and "--margin" in err and "Traceback" not in err


@pytest.mark.integration
def test_plan_to_a_goal_pose_ends_at_the_pose(tmp_path, capsys):
    """``--goal-pose`` (with ``--start``): the path starts there and ends where the end effector is at
    the pose (pinocchio FK); bad pose arguments are refused with exit 2 and a reason."""
    import numpy as np
    import pinocchio as pin
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import get_scene

    robot, sc = load_robot("jaco"), get_scene("lab", "jaco")
    start = np.asarray(sc.goal)  # the other way round from the scene's query
    xyzq = pin.SE3ToXYZQUAT(robot.frame_placement(np.asarray(sc.start)))
    out = tmp_path / "p.json"
    code, text, err = _main(["plan", "--robot", "jaco", "--scene", "lab", "--sampler", "uniform", "--budget", "60",
                             "--start=" + ",".join(map(str, start)), "--goal-pose=" + ",".join(map(str, xyzq)),
                             "--json", str(out)], capsys)
    assert code == 0, err[-2000:]
    assert "goal pose: IK solved" in text
    d = json.loads(out.read_text())
    path = np.array(d["path"])
    np.testing.assert_allclose(path[0], start)
    M = robot.frame_placement(robot.space.normalize(path[-1]))
    assert np.linalg.norm(M.translation - xyzq[:3]) <= 1e-3 and d["extra"]["ik"]["solutions"] >= 1
    R = pin.Quaternion(np.asarray(xyzq[3:])).toRotationMatrix()  # (x, y, z, w), as --goal-pose takes it
    assert np.linalg.norm(pin.log3(R.T @ M.rotation)) <= 1e-2
    assert d["planning_time"] >= d["extra"]["ik"]["seconds"] > 0  # the IK is part of the query
    for argv, reason in ((["--goal-pose", "0.5,0.1"], "expected 3 values"),
                         (["--goal-pose", "0.5,0.1,0.4", "--goal=" + ",".join(map(str, start))], "not both"),
                         (["--goal-pose", "0.5,0.1,0.4", "--position-tolerance", "0"], "position_tolerance"),
                         (["--goal-pose", "0.5,0.1,zero"], "not a list of numbers"),
                         (["--frame", "j2s6s200_link_6"], "only with --goal-pose")):
        code, _, err = _main(["plan", "--robot", "jaco", "--scene", "lab", "--sampler", "uniform", *argv], capsys)
        assert code == 2 and reason in err and "Traceback" not in err, err
    code, text, _ = _main(["plan", "--robot", "jaco", "--scene", "lab", "--sampler", "uniform", "--budget", "1",
                           "--goal-pose", "3,0,0.5"], capsys)
    assert code == 1 and "invalid_goal" in text and "out of reach" in text


@pytest.mark.integration
@pytest.mark.parametrize("mode", ["stop", "blend"])
def test_plan_with_timing_writes_a_trajectory_the_checker_accepts(tmp_path, capsys, mode):
    import numpy as np
    from pdmp.collision import CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import get_scene

    out = tmp_path / "t.json"
    code, text, err = _main(["plan", "--robot", "jaco", "--scene", "lab", "--sampler", "uniform", "--budget", "60",
                             "--seed", "0", "--timing", mode, "--velocity-scale", "0.5", "--json", str(out)], capsys)
    assert code == 0, err[-2000:]
    assert f"trajectory ({mode})" in text, text  # this path blends (no fallback: bench_timing, jaco lab seed 0)
    tr = json.loads(out.read_text())["extra"]["trajectory"]
    q, qd, t = np.array(tr["q"]), np.array(tr["qd"]), np.array(tr["t"])
    assert t[0] == 0.0 and t[-1] == pytest.approx(tr["duration"]) and np.all(np.diff(t) > 0)
    robot = load_robot("jaco")
    checker = CollisionChecker(robot, get_scene("lab", "jaco"))
    assert checker.is_valid_batch(q).all()
    assert np.all(np.abs(qd) <= np.asarray(tr["limits"]["velocity"]) * (1 + 1e-6))
    m = robot.model  # half the model's velocity limits, as asked
    full = np.array([m.velocityLimit[m.idx_vs[m.getJointId(n)]] for n in robot.joint_names])
    np.testing.assert_allclose(tr["limits"]["velocity"], 0.5 * full)
    code, _, err = _main(["plan", "--sampler", "uniform", "--timing", "stop", "--velocity-scale", "2"], capsys)
    assert code == 2 and "velocity_scale" in err


@pytest.mark.integration
def test_ctrl_c_stops_the_search_and_prints_what_it_has(tmp_path):
    """The first Ctrl-C (SIGINT to the whole process group, as a terminal sends it) ends the search:
    anytime RRT* prints its best path so far (exit 0), a search without one prints cancelled (130);
    no traceback, and the 600 s budget is not waited out."""
    import os
    import signal
    import time

    planner = "rrtstar"  # anytime: without the stop it would search for the whole budget
    p = subprocess.Popen(PDMP + ["plan", "--robot", "jaco", "--scene", "lab", "--planner", planner, "--sampler",
                                 "uniform", "--budget", "600", "--seed", "1"], cwd=tmp_path, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        seen = ""
        t_end = time.monotonic() + 120
        while "Ctrl-C stops the search" not in seen and time.monotonic() < t_end and p.poll() is None:
            seen += p.stderr.readline()
        assert "Ctrl-C stops the search" in seen, seen
        time.sleep(3.0)  # RRT* solves jaco/lab within ~1 s here: most likely a path to print
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    err = seen + err
    assert p.returncode in (0, 130), (p.returncode, out, err[-2000:])
    assert "Traceback" not in err and f"{planner} [uniform] on jaco/lab:" in out, (out, err[-2000:])
    assert ("solved" in out) if p.returncode == 0 else ("cancelled" in out and "stop signal" in out)
