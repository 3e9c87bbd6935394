"""``pdmp request plan|planners``: talk to running planner services.

``pdmp request plan --robot panda --scene divider`` plans the scene's default query (or ``--start`` /
``--goal``) on one discovered planner and prints the reply (``--json`` for the full reply).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from pdmp_services.common import add_zenoh_args


def _vec(s: str) -> list[float]:
    return [float(x) for x in s.replace(",", " ").split()]


def _plan(args: argparse.Namespace) -> int:
    from pdmp_services.client import ClientError, PlannerClient

    start, goal = args.start, args.goal
    if start is None or goal is None:
        from pdmp.scenes.builtin import get_scene

        scene = get_scene(args.scene, args.robot)
        if scene.start is None or scene.goal is None:
            print(f"pdmp: error: scene {args.scene!r} has no default query for {args.robot}; give --start/--goal",
                  file=sys.stderr)
            return 2
        start = start or list(scene.start)
        goal = goal or list(scene.goal)
    with PlannerClient(args=args, grace=args.grace) as client:
        try:
            client.wait_for_planners(1, timeout=args.discover_timeout)
            reply = client.plan(args.robot, args.scene, np.asarray(start), np.asarray(goal), planner=args.planner,
                                budget=args.budget, seed=args.seed, sampler=args.sampler,
                                simplify=not args.no_simplify, instance=args.instance, raise_errors=False)
        except ClientError as exc:
            print(f"pdmp: error: {exc}", file=sys.stderr)
            return 1
    if args.json:
        d = reply.to_wire()
        d["path"] = np.asarray(reply.path).tolist()
        d["morphed_share"] = reply.morphed_share
        print(json.dumps(d, indent=2))
    else:
        tts = "-" if reply.time_to_solution is None else f"{reply.time_to_solution:.3f} s"
        print(f"{reply.status.value} by {reply.instance} ({reply.planner}, sampler {reply.sampler}): "
              f"time to solution {tts}, {len(reply.path)} waypoints, morphed share {reply.morphed_share:.2f}, "
              f"map {reply.map_id or '-'} v{reply.map_version}")
        if not reply.ok:
            print(f"error {reply.error_kind.value}: {reply.error_message}")
    return 0 if reply.ok else 1


def _planners(args: argparse.Namespace) -> int:
    from pdmp_services.client import PlannerClient

    with PlannerClient(args=args) as client:
        for p in client.planners(refresh=True, timeout=args.discover_timeout):
            print(p)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("request", help="send requests to running pdmp services", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="request", metavar="REQUEST", required=True)
    pp = sub.add_parser("plan", help="plan one query on a discovered planner")
    pp.add_argument("--robot", default="panda")
    pp.add_argument("--scene", default="divider", help="scene id served by the planners")
    pp.add_argument("--start", type=_vec, default=None, help="start configuration, e.g. --start=0,-0.5,... (use '=' when it begins with '-'; default: the scene's)")
    pp.add_argument("--goal", type=_vec, default=None, help="goal configuration (default: the scene's)")
    pp.add_argument("--planner", default="rrtc")
    pp.add_argument("--budget", type=float, default=5.0, help="planning budget in seconds")
    pp.add_argument("--seed", type=int, default=None)
    pp.add_argument("--sampler", choices=("pdmp", "uniform"), default="pdmp")
    pp.add_argument("--no-simplify", action="store_true")
    pp.add_argument("--instance", default=None, help="send to this planner instance (default: least loaded)")
    pp.add_argument("--grace", type=float, default=5.0, help="seconds added to the budget before timing out")
    pp.add_argument("--discover-timeout", type=float, default=10.0)
    pp.add_argument("--json", action="store_true", help="print the full reply as JSON")
    add_zenoh_args(pp, connect_timeout=10.0)
    pp.set_defaults(func=_plan)
    pl = sub.add_parser("planners", help="list the live planner instances")
    pl.add_argument("--discover-timeout", type=float, default=2.0)
    add_zenoh_args(pl, connect_timeout=10.0)
    pl.set_defaults(func=_planners)
