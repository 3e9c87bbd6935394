"""``pdmp request plan|planners|stats``: talk to running pdmp services.

``pdmp request plan --robot panda --scene divider`` plans the scene's default query (or ``--start`` /
``--goal``) on one discovered planner and prints the reply (``--json`` for the full reply).
``pdmp request stats`` listens to every service's periodic stats for ``--wait`` seconds and prints
them with the problems they show (:func:`pdmp_services.demo.health_problems`); exit code 0 when all are well, 3 when
one shows a problem, 1 when no service was heard. With ``--service`` / ``--instance`` it is a
container's healthcheck (``docker/compose.yaml``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from pdmp.types import PlanStatus
from pdmp_services.common import add_zenoh_args

from .query_args import add_query_arguments, add_timing_arguments, describe_trajectory, query_options


def _plan(args: argparse.Namespace) -> int:
    from pdmp_services.client import ClientError, PlannerClient

    opts = query_options(args)
    if opts is None:
        return 2
    goal_pose, timing = opts
    start, goal = args.start, args.goal
    if start is None or (goal is None and goal_pose is None):
        from pdmp.scenes.builtin import get_scene

        scene = get_scene(args.scene, args.robot)
        if (start is None and scene.start is None) or (goal is None and goal_pose is None and scene.goal is None):
            print(f"pdmp: error: scene {args.scene!r} has no default query for {args.robot}; give --start/--goal",
                  file=sys.stderr)
            return 2
        start = list(scene.start) if start is None else start
        goal = list(scene.goal) if goal is None and goal_pose is None else goal
    with PlannerClient(args=args, grace=args.grace) as client:
        try:
            client.wait_for_planners(1, timeout=args.discover_timeout)
            target = goal_pose if goal_pose is not None else np.asarray(goal)
            reply = client.plan(args.robot, args.scene, np.asarray(start), target, planner=args.planner,
                                budget=args.budget, seed=args.seed, sampler=args.sampler,
                                simplify=not args.no_simplify, instance=args.instance, raise_errors=False,
                                margin=args.margin, timing=timing)
        except ClientError as exc:
            print(f"pdmp: error: {exc}", file=sys.stderr)
            return 1
    if args.json:
        d = reply.to_wire()
        d["path"] = np.asarray(reply.path).tolist()
        d["morphed_share"] = reply.morphed_share
        if reply.trajectory is not None:
            tr = reply.trajectory
            d["trajectory"] = {"mode": tr.mode, "note": tr.note, "duration": tr.duration,
                               **{k: np.asarray(getattr(tr, k)).tolist() for k in ("waypoint_times", "t", "q", "qd", "qdd")}}
        print(json.dumps(d, indent=2))
    else:
        tts = "-" if reply.time_to_solution is None else f"{reply.time_to_solution:.3f} s"
        print(f"{reply.status.value} by {reply.instance} ({reply.planner}, sampler {reply.sampler}): "
              f"time to solution {tts}, {len(reply.path)} waypoints, morphed share {reply.morphed_share:.2f}, "
              f"map {reply.map_id or '-'} v{reply.map_version}" + (f", margin {reply.margin:g} m" if reply.margin else ""))
        if reply.trajectory is not None:
            tr = reply.trajectory
            peak = float(np.max(np.abs(tr.qd))) if len(tr.qd) else 0.0
            print(describe_trajectory(tr.mode, tr.duration, len(tr.waypoint_times), f"peak joint speed {peak:.2f} rad/s",
                                      tr.note))
        elif timing is not None and reply.status is PlanStatus.SOLVED:
            print("no trajectory in the reply (a planner of before timing?): time the path with pdmp.trajectory")
        if not reply.ok:
            print(f"error {reply.error_kind.value}: {reply.error_message}")
    return plan_exit_code(reply)


def plan_exit_code(reply) -> int:
    """0: a path came back; 1: a typed error (nothing planned, or the planner failed); 4: the planner
    ran and returned no path (timeout, start or goal invalid), so a script must not go on to execute."""
    if not reply.ok:
        return 1
    return 0 if reply.status is PlanStatus.SOLVED and len(reply.path) else 4


def _planners(args: argparse.Namespace) -> int:
    from pdmp_services.client import PlannerClient

    with PlannerClient(args=args) as client:
        for p in client.planners(refresh=True, timeout=args.discover_timeout):
            print(p)
    return 0


def _fmt(d: dict) -> str:
    return " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in sorted(d.items()))


def _stats(args: argparse.Namespace) -> int:
    from pdmp.protocol import Keys
    from pdmp_services.common import open_session
    from pdmp_services.demo import StatsWatcher, health_problems

    session = open_session(args)
    watcher = None
    try:
        watcher = StatsWatcher(session, Keys(args.namespace))
        time.sleep(max(0.0, args.wait))
        seen = sorted((s for s in watcher.of(args.service) if args.instance in (None, s.instance)),
                      key=lambda s: (s.service, s.instance))
    finally:
        if watcher is not None:
            watcher.close()
        session.close()
    if not seen:
        which = f"{args.service or 'service'}{f' {args.instance}' if args.instance else ''}"
        print(f"pdmp: error: no {which} published stats in namespace {args.namespace!r} within {args.wait:g} s",
              file=sys.stderr)
        return 1
    problems = {(s.service, s.instance): health_problems(s) for s in seen}
    if args.json:
        print(json.dumps([dict(s.to_wire(), problems=problems[(s.service, s.instance)]) for s in seen], indent=2))
    else:
        for s in seen:
            print(f"{s.service}/{s.instance}  up {s.uptime_s:.0f} s")
            for label, d in (("counters", s.counters), ("gauges", s.gauges), ("info", s.info),
                             ("rejected", s.rejected)):
                if d:
                    print(f"  {label:<9} {_fmt(d)}")
            for p in problems[(s.service, s.instance)]:
                print(f"  PROBLEM   {p}")
    return 3 if any(problems.values()) else 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("request", help="send requests to running pdmp services", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="request", metavar="REQUEST", required=True)
    pp = sub.add_parser("plan", help="plan one query on a discovered planner (exit 0 a path, 4 no path: timeout or "
                                     "invalid start/goal, 1 an error)")
    pp.add_argument("--robot", default="panda")
    pp.add_argument("--scene", default="divider", help="scene id served by the planners")
    add_query_arguments(pp)
    add_timing_arguments(pp)
    pp.add_argument("--planner", default="rrtc")
    pp.add_argument("--budget", type=float, default=5.0, help="planning budget in seconds")
    pp.add_argument("--seed", type=int, default=None)
    pp.add_argument("--sampler", choices=("pdmp", "uniform"), default="pdmp")
    pp.add_argument("--no-simplify", action="store_true")
    pp.add_argument("--margin", type=float, default=None,
                    help="clearance in metres the path keeps from the obstacles (0 to 1; default: the planner's "
                         "--margin, also the least it plans with)")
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
    ps = sub.add_parser("stats", help="print every service's latest stats and the problems they show")
    ps.add_argument("--service", default=None, help="only this service (planner, sampler, map-trainer, sensor, ...)")
    ps.add_argument("--instance", default=None,
                    help="only this instance (a container's healthcheck: docker/compose.yaml)")
    ps.add_argument("--wait", type=float, default=2.5, help="seconds to listen (services publish every --stats-period)")
    ps.add_argument("--json", action="store_true", help="print a JSON list of the stats, each with its problems")
    add_zenoh_args(ps, connect_timeout=10.0)
    ps.set_defaults(func=_stats)
