"""Our uniform RRT-Connect vs OMPL 2.0.1's RRTConnect on the built-in scenes, same exact checker.

For each robot x scene: the scene's query (or a seeded one, ``pdmp.inprocess.resolve_query``),
``--runs`` runs of each planner (ours seeded 0..runs-1; OMPL's global RNG seeded once), median time to
solution over all runs (unsolved runs count as the budget), success counts, median checks. Target:
ours within 2x of OMPL's median. Ours runs with ``record_sample_validity=False``: like OMPL it checks
no drawn sample for statistics only. Prints a table and writes JSON.

``rrtc-ompl-metric`` (in ``--planners``, on by default) is ours with OMPL's nearest-neighbour metric:
L1 (``RRTConnectConfig(metric="l1")``) where OMPL's space is compound (a continuous joint, the Jaco),
L2 where it is a ``RealVectorStateSpace`` (the Panda). ``ratio_matched_metric`` compares it to OMPL:
the like-for-like test of the search itself.

``--overhead`` instead measures the in-process PDMP requirement: planner iterations per second with
the bucket producer morphing in the background vs without (``pdmp.inprocess.producer_overhead``,
identical searches; target: within 10%), for ``--producer thread|process``: ``--repeats`` paired runs
in ABBA order, judged by a bootstrap interval of the median paired ratio (met / missed / undecided).

    .venv/bin/python benchmarks/bench_rrtc_vs_ompl.py --robots jaco panda --runs 10 --json out.json
    .venv/bin/python benchmarks/bench_rrtc_vs_ompl.py --overhead --robots jaco --scenes cupboard --repeats 30
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from pdmp.bench.planners import command_line, machine_info, write_json


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["jaco", "panda"])
    ap.add_argument("--scenes", nargs="+", default=None, help="default: all built-in scenes")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--budget", type=float, default=10.0)
    ap.add_argument("--planners", nargs="+", default=["rrtc", "rrtc-ompl-metric", "ompl-rrtc"],
                    help="rrtc (ours, L2), rrtc-ompl-metric (ours, OMPL's metric), ompl-rrtc, ...")
    ap.add_argument("--json", default="bench_rrtc_vs_ompl.json")
    ap.add_argument("--overhead", action="store_true", help="measure producer overhead instead")
    ap.add_argument("--producer", default="thread", choices=("thread", "process", "zenoh"),
                    help="overhead: the producer measured; zenoh = the sampler service in its own process, "
                         "publishing over zenoh into the bucket through the planner service's subscriber path")
    ap.add_argument("--iterations", type=int, default=3000,
                    help="RRT* iterations per overhead run (enough that the producer must refill the bucket; "
                         "producer_overhead's default)")
    ap.add_argument("--repeats", type=int, default=5,
                    help="overhead: paired with/without runs (ABBA order); the verdict's bootstrap interval narrows with more")
    ap.add_argument("--no-low-water", action="store_true", help="the producer refills whenever the bucket is not full (no low-water mark)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.overhead:
        return overhead(args)

    from pdmp.bucket import UniformSampler
    from pdmp.collision import CollisionChecker
    from pdmp.inprocess import resolve_query
    from pdmp.planners import default_config, make_planner
    from pdmp.planners.common import step_range
    from pdmp.planners.ompl_backend import ompl_metric, seed_ompl
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import BUILTIN_SCENES, builtin_scene

    seed_ompl(0)
    rows = []
    for rname in args.robots:
        robot = load_robot(rname)
        for sname in args.scenes or BUILTIN_SCENES:
            scene = builtin_scene(sname, robot.name)
            checker = CollisionChecker(robot, scene)
            start, goal = resolve_query(scene, robot, checker, seed=0)
            if not (checker.is_valid(start) and checker.is_valid(goal)):
                print(f"{rname} {sname}: the scene's query is invalid ({checker.explain(goal)[:80]}); "
                      "using a seeded one", flush=True)
                start, goal = resolve_query(scene, robot, checker, seed=0, use_scene=False)
            ours_range = step_range(default_config("rrtc"), robot.space)
            row = {"robot": rname, "scene": sname, "start": start.tolist(), "goal": goal.tolist(), "range": ours_range}
            for pname in args.planners:
                times, checks, ok = [], [], 0
                for i in range(args.runs):
                    # OMPL checks no drawn sample by itself, so ours does not either (record_sample_validity
                    # costs one state check per iteration, for Table 1's feasible shares only)
                    # OMPL steps as far as ours (its own default range is 4x longer, see pdmp.planners.rrtconnect)
                    if pname.startswith("ompl-"):
                        cfg, base = default_config(pname, seed=i, range=ours_range), pname
                    elif pname == "rrtc-ompl-metric":
                        cfg, base = default_config("rrtc", seed=i, record_sample_validity=False,
                                                   metric=ompl_metric(robot.space)), "rrtc"
                    else:
                        cfg, base = default_config(pname, seed=i, record_sample_validity=False), pname
                    sampler = None if pname.startswith("ompl-") else UniformSampler(
                        robot.space, np.random.default_rng(i))
                    r = make_planner(base, checker, sampler, cfg).plan(start, goal, args.budget)
                    ok += r.solved
                    times.append(r.time_to_solution if r.solved else args.budget)
                    checks.append(r.checks)
                row[pname] = {"median_time_s": float(np.median(times)), "solved": ok, "runs": args.runs,
                              "times_s": times, "median_checks": float(np.median(checks))}
            if "rrtc" in row and "ompl-rrtc" in row:
                row["ratio_ours_over_ompl"] = row["rrtc"]["median_time_s"] / max(row["ompl-rrtc"]["median_time_s"], 1e-9)
            if "rrtc-ompl-metric" in row and "ompl-rrtc" in row:
                row["ratio_matched_metric"] = (row["rrtc-ompl-metric"]["median_time_s"]
                                               / max(row["ompl-rrtc"]["median_time_s"], 1e-9))
            rows.append(row)
            cells = "  ".join(f"{p}: {row[p]['median_time_s'] * 1e3:8.1f} ms ({row[p]['solved']}/{args.runs}, "
                              f"{row[p]['median_checks']:.0f} checks)" for p in args.planners)
            ratio = f"  ratio {row['ratio_ours_over_ompl']:.2f}" if "ratio_ours_over_ompl" in row else ""
            if "ratio_matched_metric" in row:
                ratio += f"  matched-metric ratio {row['ratio_matched_metric']:.2f}"
            print(f"{rname:6s} {sname:9s} {cells}{ratio}", flush=True)
    out = {"benchmark": "rrtc_vs_ompl", "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "machine": machine_info(), "command": command_line(), "budget_s": args.budget, "runs": args.runs, "rows": rows}
    print(f"wrote {write_json(args.json, out)}")
    return 0


def overhead(args) -> int:
    if args.producer != "zenoh":
        return _overhead(args, None)
    from pdmp_services.bench_zenoh import ZenohSamplerFeeds

    with ZenohSamplerFeeds(low_water=not args.no_low_water) as feeds:
        return _overhead(args, feeds)


def _overhead(args, feeds) -> int:
    from pdmp.inprocess import load_map_for, producer_overhead
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import BUILTIN_SCENES, builtin_scene

    rows = []
    for rname in args.robots:
        robot = load_robot(rname)
        for sname in args.scenes or BUILTIN_SCENES:
            scene = builtin_scene(sname, robot.name)
            net, _ = load_map_for(scene)
            factory = None if feeds is None else (
                lambda b, robot=robot, scene=scene, net=net: feeds(robot, scene, net, b))
            d = producer_overhead(robot, scene, net, iterations=args.iterations, producer=args.producer,
                                  repeats=args.repeats, low_water=not args.no_low_water, producer_factory=factory)
            d.update(robot=rname, scene=sname, producer=args.producer)
            if not d["valid"]:
                print(f"{rname} {sname}: the producer pushed nothing while planning; raise --iterations", flush=True)
            rows.append(d)
            print(f"{rname:6s} {sname:9s} producer={args.producer} low_water={d['low_water']}: {d['median_without']:.1f} it/s without, "
                  f"{d['median_with']:.1f} it/s with (ratio {d['ratio_with_over_without']:.3f}); "
                  f"morphed/s during planning {np.median(d['morphed_per_s_during_planning']):.0f}", flush=True)
            pr = d["paired"]
            print(f"{'':16s} paired ratio median {pr['median']:.3f}, {pr['confidence']:.0%} interval "
                  f"[{pr['ci_low']:.3f}, {pr['ci_high']:.3f}] over {pr['repeats']} repeats: bound {pr['bound']} "
                  f"{pr['verdict']}; planner CPU share without/with {d['cpu_share_median']['without']:.3f}/"
                  f"{d['cpu_share_median']['with']:.3f}", flush=True)
    out = {"benchmark": "inprocess_producer_overhead", "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "machine": machine_info(), "command": command_line(), "cuda": torch.cuda.is_available(), "rows": rows}
    print(f"wrote {write_json(args.json, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
