"""Benchmark: seeded simplification (pdmp.planners.simplify) against OMPL's PathSimplifier.simplify.

For every (robot, scene, seed) it plans the built-in query with uniform RRT-Connect (unsimplified),
then simplifies the path both ways on the same checker: OMPL's ``simplify`` (the project's simplifier
until the fifteenth session, with its 0.5 s bound) and ours (``simplify_path`` with the planners'
default 2 s backstop). For each it records the seconds, waypoints and joint-space length, whether the
result passes the dense re-check that :func:`pdmp.planners.common.finish` applies (resolution / 5; a
failing result is thrown away there and the raw path returned), and whether a second call gives the
same path (ours with an OMPL planner run in between, as in a planner service). Prints one line per
path and a summary; writes JSON.

    .venv/bin/python benchmarks/bench_simplify.py --seeds 0 1 2 --json results/planners/simplify.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from pdmp.bench.planners import add_grid_arguments, iter_grid, save_benchmark


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_grid_arguments(ap, "bench_simplify.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from pdmp.inprocess import plan_once
    from pdmp.planners import OMPLConfig, make_planner
    from pdmp.planners.common import CommonConfig, path_cost, validator_resolution, verify_path
    from pdmp.planners.ompl_backend import OMPLSpace, _ompl
    from pdmp.planners.simplify import simplify_path

    _, og, _ = _ompl()
    backstop = CommonConfig().simplify_time
    rows = []
    for rname, robot, sname, checker, seed in iter_grid(args):
        sp, fine = robot.space, validator_resolution(checker) / 5.0  # the old dense re-check's resolution
        r = plan_once(rname, sname, planner="rrtc", sampler="uniform", budget_s=args.budget, seed=seed)
        if not r.solved:
            print(f"{rname:6s} {sname:9s} seed {seed}: {r.status.value}, skipped")
            continue
        raw = np.asarray(r.path, dtype=float)
        row = {"robot": rname, "scene": sname, "seed": seed, "waypoints": len(raw), "length": path_cost(sp, raw)}
        outs = []
        for _ in range(2):
            osp = OMPLSpace(sp, checker)
            p = osp.path_from_array(raw)
            t0 = time.perf_counter()
            og.PathSimplifier(osp.si).simplify(p, 0.5)
            outs.append((osp.path_to_array(p), time.perf_counter() - t0))
        P, el = outs[0]
        row["ompl"] = {"seconds": el, "waypoints": len(P), "length": path_cost(sp, P),
                       "dense_ok": bool(verify_path(checker, sp, P, fine)[0]),
                       "repeatable": bool(np.array_equal(P, outs[1][0]))}
        mine = []
        for _ in range(2):
            t0 = time.perf_counter()
            s = simplify_path(checker, sp, raw, max_time=backstop, seed=seed)
            mine.append((s, time.perf_counter() - t0))
            make_planner("ompl-rrtc", checker, None, OMPLConfig(seed=seed)).plan(raw[0], raw[-1], 5.0)
        s, el = mine[0]
        row["ours"] = {"seconds": el, "waypoints": len(s.path), "length": path_cost(sp, s.path),
                       "shortcuts": s.shortcuts, "attempts": s.attempts, "truncated": s.truncated,
                       "dense_ok": bool(verify_path(checker, sp, s.path, fine)[0]),
                       "repeatable": bool(np.array_equal(s.path, mine[1][0].path))}
        rows.append(row)
        o, m = row["ompl"], row["ours"]
        print(f"{rname:6s} {sname:9s} seed {seed}: {len(raw):3d} wp, length {row['length']:6.2f} | OMPL "
              f"{o['seconds']:.2f} s {o['waypoints']:3d} wp {o['length']:6.2f} dense {o['dense_ok']!s:5s} "
              f"repeat {o['repeatable']!s:5s} | ours {m['seconds']:.2f} s {m['waypoints']:3d} wp "
              f"{m['length']:6.2f} dense {m['dense_ok']!s:5s} repeat {m['repeatable']!s:5s}"
              f"{' TRUNCATED' if m['truncated'] else ''}", flush=True)

    def med(key, field):
        return float(np.median([x[key][field] for x in rows])) if rows else None

    summary = {"paths": len(rows)}
    for key in ("ompl", "ours"):
        summary[key] = {
            "dense_ok": sum(x[key]["dense_ok"] for x in rows), "repeatable": sum(x[key]["repeatable"] for x in rows),
            "seconds_median": med(key, "seconds"), "seconds_max": max((x[key]["seconds"] for x in rows), default=None),
            "waypoints_median": med(key, "waypoints"),
            "length_ratio_median": float(np.median([x[key]["length"] / x["length"] for x in rows])) if rows else None,
        }
    summary["ours"]["truncated"] = sum(x["ours"]["truncated"] for x in rows)
    summary["ours_shorter"] = sum(x["ours"]["length"] < x["ompl"]["length"] for x in rows)
    print("summary:", summary)
    save_benchmark(args.json, "bench_simplify", {"budget_s": args.budget, "backstop_s": backstop, "rows": rows,
                                                 "summary": summary})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
