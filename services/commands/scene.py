"""``pdmp scene show|list|mbm-count``: inspect built-in / YAML scenes and the MotionBenchMaker problems."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

DEFAULT_MBM = Path(__file__).resolve().parents[2].parent / "shared" / "benchmarks" / "mbm-panda"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("scene", help="inspect scenes: show, list, mbm-count")
    sub = p.add_subparsers(dest="scene_command", metavar="SUBCOMMAND")

    show = sub.add_parser("show", help="summarise a scene and its default query; optional JSON and PNG")
    show.add_argument("name", help="built-in scene (divider, cupboard, lab) or a pdmp YAML scene file")
    show.add_argument("--robot", "-r", default="panda", help="panda, ur5 or jaco (default panda)")
    show.add_argument("--json", type=Path, help="write the summary as JSON to this file")
    show.add_argument("--png", type=Path, help="render the robot at start and goal to this PNG")
    show.add_argument("--resolution", type=float, default=0.05, help="motion check step in rad (default 0.05)")
    show.set_defaults(func=cmd_show)

    ls = sub.add_parser("list", help="list the built-in scenes and robots")
    ls.set_defaults(func=cmd_list)

    mbm = sub.add_parser("mbm-count", help="per MotionBenchMaker set: problems whose start and goal are valid")
    mbm.add_argument("--problems", type=Path, default=DEFAULT_MBM,
                     help=f"folder of set folders, or one set folder (default {DEFAULT_MBM})")
    mbm.add_argument("--json", type=Path, help="write the counts as JSON to this file")
    mbm.set_defaults(func=cmd_mbm_count)
    speed = sub.add_parser("check-speed", help="time the exact checker (us per configuration), print and save JSON")
    speed.add_argument("name", help="built-in scene or YAML file")
    speed.add_argument("--robot", "-r", default="panda")
    speed.add_argument("--samples", "-n", type=int, default=2000, help="uniform configurations to check")
    speed.add_argument("--threads", type=int, default=2, help="threads for the parallel batch timing")
    speed.add_argument("--seed", type=int, default=0)
    speed.add_argument("--json", type=Path, help="write the timings as JSON to this file")
    speed.set_defaults(func=cmd_check_speed)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _fmt(q) -> str:
    return "[" + ", ".join(f"{v:.4f}" for v in q) + "]" if q is not None else "none"


def scene_summary(scene_name: str, robot_name: str, resolution: float = 0.05) -> dict:
    """The summary ``pdmp scene show`` prints and writes (also used by tests)."""
    from pdmp.collision import CheckerConfig, CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes import get_scene

    robot = load_robot(robot_name)
    scene = get_scene(scene_name, robot.name)
    checker = CollisionChecker(robot, scene, CheckerConfig(resolution=resolution))
    out: dict = {
        "scene": scene.name,
        "robot": robot.name,
        "description": scene.description,
        "obstacles": [
            {"name": o.name, "shape": o.shape, "size": list(o.size), "position": list(o.pose.position),
             "orientation": list(o.pose.quaternion), **({"mesh": o.mesh_path} if o.mesh_path else {})}
            for o in scene.obstacles
        ],
        "workspace": [list(scene.workspace[0]), list(scene.workspace[1])],
        "joint_names": list(robot.space.names),
        "start": list(scene.start) if scene.start is not None else None,
        "goal": list(scene.goal) if scene.goal is not None else None,
        "start_valid": None,
        "goal_valid": None,
        "straight_line_valid": None,
        "straight_line_collision": None,
        "ignored_base_pairs": [list(p) for p in checker.ignored_pairs],
    }
    if scene.start is None or scene.goal is None:
        return out
    s, g = np.array(scene.start), np.array(scene.goal)
    out["start_valid"] = checker.is_valid(s)
    out["goal_valid"] = checker.is_valid(g)
    out["start_explain"] = checker.explain(s)
    out["goal_explain"] = checker.explain(g)
    checker.reset_counts()
    out["straight_line_valid"] = checker.motion_valid(s, g)
    out["straight_line_checks"] = checker.checks
    bad = checker.first_invalid_state(s, g)
    if bad is not None:
        out["straight_line_collision"] = {
            "pair": list(checker.first_collision(bad) or ()),
            "explain": checker.explain(bad),
            "t": float(np.max(np.abs(checker.space.difference(s, bad))) / max(
                float(np.max(np.abs(checker.space.difference(s, g)))), 1e-12)),
        }
    return out


def cmd_show(args) -> int:
    from pdmp.robots import load_robot
    from pdmp.scenes import get_scene

    info = scene_summary(str(args.name), args.robot, args.resolution)
    print(f"scene {info['scene']} with robot {info['robot']}: {info['description']}")
    print(f"obstacles ({len(info['obstacles'])}):")
    for o in info["obstacles"]:
        size = ", ".join(f"{v:.3g}" for v in o["size"]) if o["size"] else o.get("mesh", "")
        pos = ", ".join(f"{v:.3f}" for v in o["position"])
        print(f"  {o['name']:<18} {o['shape']:<8} size ({size})  at ({pos})")
    print(f"joints: {', '.join(info['joint_names'])}")
    print(f"start: {_fmt(info['start'])}")
    print(f"goal:  {_fmt(info['goal'])}")
    if info["start"] is not None:
        print(f"start valid: {info['start_valid']}" + ("" if info["start_valid"] else f" ({info['start_explain']})"))
        print(f"goal valid:  {info['goal_valid']}" + ("" if info["goal_valid"] else f" ({info['goal_explain']})"))
        line = f"straight segment valid: {info['straight_line_valid']} ({info['straight_line_checks']} states checked)"
        print(line)
        col = info["straight_line_collision"]
        if col:
            print(f"  first collision found at t={col['t']:.2f}: {' <-> '.join(col['pair']) or col['explain']}")
    else:
        print("no default start/goal for this robot")
    if info["ignored_base_pairs"]:
        print("ignored (base touching obstacle): " + ", ".join(" <-> ".join(p) for p in info["ignored_base_pairs"]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(info, indent=2))
        print(f"wrote {args.json}")
    if args.png:
        from pdmp.render import render_scene_png

        robot = load_robot(args.robot)
        scene = get_scene(str(args.name), robot.name)
        configs = []
        if scene.start is not None:
            configs = [("start", np.array(scene.start)), ("goal", np.array(scene.goal))]
        render_scene_png(robot, scene, configs, args.png)
        print(f"wrote {args.png}")
    return 0


def cmd_list(args) -> int:
    from pdmp.robots import BUILTIN_ROBOTS
    from pdmp.scenes import BUILTIN_SCENES, builtin_scene

    print("built-in scenes (each for robots " + ", ".join(BUILTIN_ROBOTS) + "):")
    for name in BUILTIN_SCENES:
        s = builtin_scene(name, BUILTIN_ROBOTS[0])
        print(f"  {name:<10} {len(s.obstacles):>2} obstacles  {s.description}")
    return 0


def mbm_counts(problems: Path) -> list[dict]:
    """Per set: number of problems and of those whose start and goal the exact checker finds valid."""
    from pdmp.collision import CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes import iter_problem_sets

    robot = load_robot("panda")
    rows = []
    for set_name, probs in iter_problem_sets(problems, robot):
        valid, base = 0, 0
        invalid = []
        for p in probs:
            c = CollisionChecker(robot, p.scene)
            base += bool(c.ignored_pairs)
            if c.is_valid(p.start) and c.is_valid(p.goal):
                valid += 1
            else:
                bad = p.start if not c.is_valid(p.start) else p.goal
                invalid.append({"problem": p.name, "reason": c.explain(bad)})
        rows.append({"set": set_name, "problems": len(probs), "valid": valid,
                     "base_touching": base, "invalid": invalid})
    return rows


def cmd_mbm_count(args) -> int:
    t0 = time.perf_counter()
    rows = mbm_counts(args.problems)
    print(f"{'set':<18} {'problems':>8} {'valid':>6}")
    for r in rows:
        print(f"{r['set']:<18} {r['problems']:>8} {r['valid']:>6}")
        for bad in r["invalid"]:
            print(f"    invalid {bad['problem']}: {bad['reason']}")
    print(f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"problems_dir": str(args.problems), "sets": rows}, indent=2))
        print(f"wrote {args.json}")
    return 0


def check_speed(scene_name: str, robot_name: str, n: int, threads: int, seed: int) -> dict:
    """Microseconds per configuration of ``is_valid`` (loop), ``is_valid_batch`` (1 and ``threads``
    threads) and per state of ``motion_valid`` on uniform samples."""
    from pdmp.collision import CheckerConfig, CollisionChecker
    from pdmp.robots import load_robot
    from pdmp.scenes import get_scene

    robot = load_robot(robot_name)
    scene = get_scene(scene_name, robot.name)
    rng = np.random.default_rng(seed)
    Q = robot.space.sample_uniform(rng, n)
    c1 = CollisionChecker(robot, scene)
    t = time.perf_counter()
    single = np.array([c1.is_valid(q) for q in Q])
    t_single = time.perf_counter() - t
    t = time.perf_counter()
    b1 = c1.is_valid_batch(Q)
    t_b1 = time.perf_counter() - t
    cn = CollisionChecker(robot, scene, CheckerConfig(num_threads=threads))
    cn.is_valid_batch(Q[:threads * 8])  # build the pool outside the timing
    t = time.perf_counter()
    bn = cn.is_valid_batch(Q)
    t_bn = time.perf_counter() - t
    pairs = Q[single][: 2 * (min(200, int(single.sum())) // 2)].reshape(-1, 2, robot.dof)
    c1.reset_counts()
    t = time.perf_counter()
    edges_ok = sum(c1.motion_valid(a, b) for a, b in pairs)
    t_m = time.perf_counter() - t
    return {
        "scene": scene.name, "robot": robot.name, "samples": n, "seed": seed,
        "valid_fraction": float(single.mean()),
        "batch_matches_single": bool((b1 == single).all() and (bn == single).all()),
        "us_per_check_single": 1e6 * t_single / n,
        "us_per_check_batch_1thread": 1e6 * t_b1 / n,
        f"us_per_check_batch_{threads}threads": 1e6 * t_bn / n,
        "motion_edges": len(pairs), "motion_edges_valid": int(edges_ok),
        "motion_states_checked": c1.checks,
        "us_per_motion_state": 1e6 * t_m / max(c1.checks, 1),
    }


def cmd_check_speed(args) -> int:
    import torch

    torch.set_num_threads(1)
    info = check_speed(str(args.name), args.robot, args.samples, args.threads, args.seed)
    for k, v in info.items():
        print(f"{k:>32}: {v:.2f}" if isinstance(v, float) else f"{k:>32}: {v}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(info, indent=2))
        print(f"wrote {args.json}")
    return 0
