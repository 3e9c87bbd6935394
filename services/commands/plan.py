"""``pdmp plan``: plan one query in-process and print the result (optionally save it as JSON)."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from pathlib import Path


def register(subparsers) -> None:
    from pdmp.planners import PLANNER_NAMES

    p = subparsers.add_parser("plan", help="plan one query in-process (no services needed)",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--robot", default="jaco", help="built-in robot: panda, ur5, jaco")
    p.add_argument("--scene", default="cupboard", help="built-in scene name or a pdmp scene YAML")
    p.add_argument("--planner", default="rrtc", choices=PLANNER_NAMES)
    p.add_argument("--sampler", default="pdmp", choices=("pdmp", "uniform"),
                   help="pdmp: the bucket of morphed samples (learns or loads the scene's map); uniform: prior")
    p.add_argument("--budget", type=float, default=5.0, help="seconds")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--warmup", type=float, default=0.0, help="seconds the bucket fills before planning")
    p.add_argument("--simplify", action="store_true", help="shorten the path by seeded shortcuts (reproducible for --seed)")
    p.add_argument("--margin", type=float, default=0.0,
                   help="clearance in metres kept from the scene's obstacles (0: contact)")
    p.add_argument("--verify-resolution", type=float, default=None,
                   help="re-check of the returned edges (default: each whole motion certified free, pdmp.certify, "
                        "where the robot allows it); 0 insists on certificates; R > 0 tests states R rad apart")
    from pdmp.mixture import add_defensive_argument

    from .query_args import add_query_arguments, add_timing_arguments

    add_query_arguments(p)
    add_timing_arguments(p)  # the JSON's extra.trajectory

    add_defensive_argument(p)
    p.add_argument("--json", type=Path, default=None, help="write the PlanResult fields to FILE")
    p.set_defaults(func=run)


class _InterruptStops:
    """While planning, the first SIGINT (Ctrl-C) sets ``stop``: the search ends and its result (the best
    path so far, or cancelled) is printed; a second one interrupts as usual."""

    def __init__(self) -> None:
        self.stop = threading.Event()
        self._old = None

    def _handler(self, signum, frame) -> None:
        if self.stop.is_set():
            raise KeyboardInterrupt
        self.stop.set()

    def arm(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # signal handlers belong to the main thread (an embedding caller's thread: plain)
        print("planning (Ctrl-C stops the search and prints what it has)", file=sys.stderr, flush=True)
        self._old = signal.signal(signal.SIGINT, self._handler)

    def disarm(self) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


def run(args) -> int:
    import numpy as np
    import torch
    from pdmp.bench.planners import defensive_from_args
    from pdmp.collision import CheckerConfig
    from pdmp.inprocess import plan_once
    from pdmp.types import PlanStatus

    from .query_args import describe_trajectory, query_options

    try:
        CheckerConfig(margin=args.margin)
    except ValueError as exc:
        print(f"pdmp: error: --margin: {exc}", file=sys.stderr)
        return 2
    if args.verify_resolution is not None and not (math.isfinite(args.verify_resolution)
                                                   and args.verify_resolution >= 0):
        print(f"pdmp: error: --verify-resolution must be 0 (certified) or a positive number of rad, "
              f"got {args.verify_resolution}", file=sys.stderr)
        return 2
    opts = query_options(args)
    if opts is None:
        return 2
    goal_pose, timing = opts
    torch.set_num_threads(1)
    interrupt = _InterruptStops()
    try:
        r = plan_once(args.robot, args.scene, planner=args.planner, sampler=args.sampler, budget_s=args.budget,
                      seed=args.seed, simplify=args.simplify, warmup_s=args.warmup,
                      defensive=defensive_from_args(args), margin=args.margin, stop=interrupt.stop,
                      on_search=interrupt.arm, start=args.start, goal=args.goal, goal_pose=goal_pose,
                      timing=timing, verify_resolution=args.verify_resolution)
    finally:
        interrupt.disarm()
    d = r.to_dict()
    d["extra"] = {k: v for k, v in d["extra"].items() if k != "unverified_path"}
    tts = "-" if d["time_to_solution"] is None else f"{d['time_to_solution']:.3f} s"
    cost = "-" if d["cost"] is None else f"{d['cost']:.3f}"
    print(f"{r.planner} [{r.sampler}] on {args.robot}/{args.scene}: {r.status.value} -- {r.message}")
    print(f"  time to solution {tts}, cost {cost}, waypoints {len(r.path)}, iterations {r.iterations}, "
          f"checks {r.checks}")
    if "ik" in r.extra:
        ik = r.extra["ik"]
        print(f"  goal pose: IK {ik['status']}, {ik['solutions']} valid solution(s) in {ik['restarts']} restart(s), "
              f"{ik['seconds']:.2f} s, error {ik['position_error'] * 1e3:.2f} mm / {ik['orientation_error']:.4f} rad")
    print(f"  samples morphed {r.samples_morphed} (valid {r.samples_morphed_valid}), prior {r.samples_prior} "
          f"(valid {r.samples_prior_valid}), morphed share {r.morphed_share:.2f}")
    if "trajectory" in d["extra"]:
        tr = d["extra"]["trajectory"]
        peak = float(np.max(np.abs(np.asarray(tr["qd"])) / np.asarray(tr["limits"]["velocity"])))
        print("  " + describe_trajectory(tr["mode"], tr["duration"], len(tr["waypoint_times"]),
                                         f"peak speed {peak:.0%} of the limit", tr["note"]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(d, indent=1, default=_jsonable))
        print(f"  wrote {args.json}", file=sys.stderr)
    if r.status is PlanStatus.CANCELLED:
        return 130  # interrupted, as a shell reports Ctrl-C
    return 0 if r.solved else 1


def _jsonable(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)
