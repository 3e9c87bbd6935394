"""Offline search and hardness measurement for the built-in scenes' default start/goal.

Reproduces ``QUERIES`` in ``pdmp.scenes.builtin``:

1. IK (scipy least squares on pinocchio FK, random restarts) to a few pre-grasp targets per side
   (start side, goal side) of each scene, keeping only solutions the exact checker accepts;
2. pairs (start, goal) whose straight joint-space segment collides;
3. hardness by OMPL RRT-Connect with uniform sampling (default range, 0.05 rad edge resolution):
   screen one run per pair, keep the pair with the most tree states that every confirming run
   solves within the budget.

Usage (from the repo root)::

    .venv/bin/python scripts/find_queries.py search cupboard panda [--seed 0]
    .venv/bin/python scripts/find_queries.py measure [--runs 5] [--json out.json] [SCENE ROBOT ...]

``search`` prints a ``BEST {json}`` line with start/goal to paste into ``QUERIES``; ``measure``
prints the hardness of the current ``QUERIES`` (tree states, checks, seconds per run, medians).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

torch.set_num_threads(1)
import pinocchio as pin  # noqa: E402
from ompl import base as ob  # noqa: E402
from ompl import geometric as og  # noqa: E402
from ompl import util as ou  # noqa: E402
from pdmp.collision import CollisionChecker  # noqa: E402
from pdmp.robots import load_robot  # noqa: E402
from pdmp.scenes.builtin import BUILTIN_SCENES, LAYOUT, OVERRIDES, builtin_scene  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

ou.setLogLevel(ou.LOG_WARN)

DOWN, FWD, MY = (0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0)
X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
ROBOTS = ("panda", "ur5", "jaco")

# Per scene: (start targets, goal targets); each (position at s = 1 above the table top,
# approach axis of the end-effector frame, finger axis (Panda only)).
TARGETS = {
    "divider": (
        [((0.60, 0.30, 0.26), DOWN, Y), ((0.60, 0.29, 0.30), DOWN, Y), ((0.61, 0.30, 0.24), DOWN, Y)],
        [((0.60, -0.30, 0.26), DOWN, Y), ((0.60, -0.29, 0.30), DOWN, Y), ((0.61, -0.30, 0.24), DOWN, Y)],
    ),
    "cupboard": (
        [((0.60, 0.0, 0.15), FWD, Y), ((0.62, 0.05, 0.16), FWD, Y), ((0.58, -0.05, 0.14), FWD, Y)],
        [((0.60, 0.0, 0.45), FWD, Y), ((0.62, -0.05, 0.46), FWD, Y), ((0.58, 0.05, 0.44), FWD, Y)],
    ),
    "lab": (
        [((0.55, 0.56, 0.26), DOWN, Y), ((0.53, 0.55, 0.28), DOWN, Y), ((0.56, 0.57, 0.25), DOWN, Y)],
        [((0.50, -0.56, 0.15), MY, X), ((0.48, -0.54, 0.16), MY, X), ((0.52, -0.58, 0.14), MY, X)],
    ),
}
# (scene, robot) targets that differ from the scene's: deeper into the shelves (hard queries).
DEEP_LAB = (  # pick low between the table objects; place deep in the bottom shelf
    [((0.55, 0.56, 0.18), DOWN, Y), ((0.53, 0.55, 0.20), DOWN, Y), ((0.56, 0.57, 0.17), DOWN, Y)],
    [((0.48, -0.63, 0.13), MY, X), ((0.47, -0.62, 0.14), MY, X), ((0.49, -0.64, 0.12), MY, X)],
)
DEEPER_LAB = (DEEP_LAB[0], [  # the slim Jaco reaches further in
    ((0.49, -0.68, 0.12), MY, X), ((0.48, -0.67, 0.13), MY, X), ((0.50, -0.69, 0.12), MY, X)])
DEEP_CUPBOARD = (  # from deep inside the bottom compartment to deep inside the middle one
    [((0.70, 0.0, 0.13), FWD, Y), ((0.72, 0.03, 0.14), FWD, Y), ((0.68, -0.03, 0.12), FWD, Y)],
    [((0.70, 0.0, 0.43), FWD, Y), ((0.72, -0.03, 0.44), FWD, Y), ((0.68, 0.03, 0.42), FWD, Y)],
)
UR5_LAB = (DEEP_LAB[0], [  # the UR5's taller bottom compartment (bottom_h 0.36); found with IK seed 9
    ((0.48, -0.63, 0.14), MY, X), ((0.47, -0.62, 0.15), MY, X), ((0.49, -0.64, 0.13), MY, X)])
TARGET_OVERRIDES: dict[tuple[str, str], tuple[list, list]] = {
    ("lab", "ur5"): UR5_LAB,
    ("cupboard", "panda"): DEEP_CUPBOARD,
    ("lab", "panda"): DEEP_LAB,
    ("lab", "jaco"): DEEPER_LAB,
}
FINGER_AXIS_ROBOTS = ("panda",)  # only the Panda's hand has a preferred roll (its wide fingers)
Z_OFFSET = {("divider", "jaco"): 0.08}
APPROACH_COLUMN = {"jaco": 0}  # which column of the ee rotation is the approach axis
APPROACH_COLUMN_SIDE = {("lab", "jaco", 0): 2}


def ik(robot, target, axis, rng, tries=30, finger=None, col=2):
    """IK to ``target`` (3,) with ee column ``col`` along ``axis``; returns valid-limit solutions."""
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId(robot.ee_frame)
    lo, hi = robot.space.lower, robot.space.upper
    axis = np.asarray(axis, float)
    sols = []
    for _ in range(tries):
        def res(q):
            pin.framesForwardKinematics(model, data, robot.to_pin(q))
            M = data.oMf[fid]
            r = [M.translation - target, 0.3 * (M.rotation[:, col] - axis)]
            if finger is not None:
                r.append(0.2 * np.cross(M.rotation[:, 1], finger))
            return np.concatenate(r)

        r = least_squares(res, rng.uniform(lo, hi), bounds=(lo + 1e-6, hi - 1e-6), xtol=1e-10,
                          ftol=1e-10, max_nfev=300)
        if np.linalg.norm(r.fun) < 1e-3:
            sols.append(r.x)
    return sols


def rrt_connect(checker, start, goal, seed, budget=10.0):
    """One OMPL RRT-Connect run (uniform sampling): (solved, tree states, checks, seconds)."""
    dof = checker.dof
    sp = ob.RealVectorStateSpace(dof)
    b = ob.RealVectorBounds(dof)
    for i in range(dof):
        b.setLow(i, float(checker.space.lower[i]))
        b.setHigh(i, float(checker.space.upper[i]))
    sp.setBounds(b)
    ou.RNG.setSeed(seed)
    ss = og.SimpleSetup(sp)
    ss.setStateValidityChecker(lambda s: checker.is_valid(np.array([s[i] for i in range(dof)])))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.05 / sp.getMaximumExtent())
    st, gl = sp.allocState(), sp.allocState()
    for i in range(dof):
        st[i], gl[i] = float(start[i]), float(goal[i])
    ss.setStartAndGoalStates(st, gl)
    ss.setPlanner(og.RRTConnect(si))
    checker.reset_counts()
    t = time.perf_counter()
    solved = ss.solve(budget)
    dt = time.perf_counter() - t
    pd = ob.PlannerData(si)
    ss.getPlannerData(pd)
    return bool(solved) and ss.haveExactSolutionPath(), pd.numVertices(), checker.checks, dt


def search(scene_name, robot_name, seed=0, screen=12, budget=10.0, confirm=3):
    robot = load_robot(robot_name)
    ch = CollisionChecker(robot, builtin_scene(scene_name, robot_name))
    s = OVERRIDES.get((scene_name, robot.name), {}).get("s", LAYOUT[robot.name]["s"])
    z = LAYOUT[robot.name]["z"] + Z_OFFSET.get((scene_name, robot.name), 0.0)
    targets = TARGET_OVERRIDES.get((scene_name, robot.name), TARGETS[scene_name])
    rng = np.random.default_rng(seed)
    cands = []
    for side in (0, 1):
        cs = []
        col = APPROACH_COLUMN_SIDE.get((scene_name, robot.name, side), APPROACH_COLUMN.get(robot.name, 2))
        for p, axis, finger in targets[side]:
            tgt = np.array([p[0] * s, p[1] * s, p[2] + z])
            fa = np.asarray(finger, float) if robot.name in FINGER_AXIS_ROBOTS else None
            cs += [q for q in ik(robot, tgt, axis, rng, finger=fa, col=col) if ch.is_valid(q)]
        cands.append(cs)
        print(scene_name, robot_name, "side", side, "valid IK", len(cs), flush=True)
    pairs = sorted(((float(np.linalg.norm(a - b)), a, b) for a in cands[0] for b in cands[1]
                    if not ch.motion_valid(a, b)), key=lambda x: x[0])
    print("colliding pairs", len(pairs), flush=True)
    screened = []
    for _, a, b in pairs[:: max(1, len(pairs) // screen)][:screen]:
        r = rrt_connect(ch, a, b, 1, budget=4.0)
        print("  screen", r[0], r[1], r[2], round(r[3], 2), flush=True)
        # unsolved in the short screen may still solve within the full budget: confirm those after
        # the solved ones, hardest first
        screened.append((not r[0], -r[1], a, b))
    screened.sort(key=lambda x: x[:2])
    for *_, a, b in screened[:3]:
        runs = []
        for sd in range(2, 2 + confirm):
            runs.append(rrt_connect(ch, a, b, sd, budget=budget))
            if not runs[-1][0]:
                break
        ok = len(runs) == confirm and all(r[0] for r in runs)
        print("  pair", ok, [r[1] for r in runs], [r[2] for r in runs], [round(r[3], 2) for r in runs], flush=True)
        if ok:
            out = {"scene": scene_name, "robot": robot_name, "start": [round(float(v), 4) for v in a],
                   "goal": [round(float(v), 4) for v in b],
                   "median_states": float(np.median([r[1] for r in runs])), "runs": runs}
            print("BEST", json.dumps(out), flush=True)
            return out
    print("NO PAIR", scene_name, robot_name, flush=True)
    return None


def measure(combos, runs=5, budget=10.0):
    """Hardness of the current default queries: ``runs`` seeded RRT-Connect runs per combination."""
    table = []
    for scene_name, robot_name in combos:
        robot = load_robot(robot_name)
        scene = builtin_scene(scene_name, robot_name)
        ch = CollisionChecker(robot, scene)
        rs = [rrt_connect(ch, np.array(scene.start), np.array(scene.goal), sd, budget) for sd in range(1, runs + 1)]
        row = {"scene": scene_name, "robot": robot_name, "solved": sum(r[0] for r in rs), "runs": runs,
               "states": [r[1] for r in rs], "checks": [r[2] for r in rs], "seconds": [round(r[3], 3) for r in rs],
               "median_states": float(np.median([r[1] for r in rs])),
               "median_seconds": round(float(np.median([r[3] for r in rs])), 3)}
        print(f"{scene_name:9s} {robot_name:6s} solved {row['solved']}/{runs} states {row['states']} "
              f"checks {row['checks']} s {row['seconds']} | median {row['median_states']:.0f} states "
              f"{row['median_seconds']:.2f} s", flush=True)
        table.append(row)
    return table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("search")
    s.add_argument("scene", choices=BUILTIN_SCENES)
    s.add_argument("robot", choices=ROBOTS)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--screen", type=int, default=12, help="pairs screened by one short run each")
    m = sub.add_parser("measure")
    m.add_argument("pairs", nargs="*", help="SCENE ROBOT [SCENE ROBOT ...] (default: all nine)")
    m.add_argument("--runs", type=int, default=5)
    m.add_argument("--budget", type=float, default=10.0)
    m.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.cmd == "search":
        search(a.scene, a.robot, a.seed, screen=a.screen)
        return 0
    if len(a.pairs) % 2:
        ap.error("measure takes SCENE ROBOT pairs")
    combos = list(zip(a.pairs[::2], a.pairs[1::2], strict=True)) or [(sc, r) for sc in BUILTIN_SCENES for r in ROBOTS]
    table = measure(combos, a.runs, a.budget)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(table, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
