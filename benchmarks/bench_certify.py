"""Benchmark: certified re-check of returned edges (pdmp.certify) against the dense check it replaced.

For every (robot, scene, seed) it plans the built-in query with uniform RRT-Connect, simplified as the
planner service does, twice (and a third time unsimplified, below): with the re-check of returned edges at resolution 0.01 rad (the dense
check, the default until the sixteenth session) and certified (``verify_resolution=None``, now the
default: :func:`pdmp.planners.common.fine_resolution`). It records status, planning time, the time
after the search (simplification and re-check), post-search checks and path length for both, and
certifies every segment of the dense-checked path on a fresh checker: how many such paths, which
passed the dense check, are not proved free, and why. The same for the raw (unsimplified) path with
the dense check (``dense_raw``). Prints one line per query and a summary; writes JSON.

    .venv/bin/python benchmarks/bench_certify.py --seeds 0 1 2 --json results/planners/certify.json
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
import torch
from pdmp.bench.planners import add_grid_arguments, iter_grid, save_benchmark

DENSE = 0.01  # rad: resolution / 5 at the default search resolution 0.05


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_grid_arguments(ap, "bench_certify.json", budget=20.0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from pdmp.inprocess import plan_once
    from pdmp.planners.common import path_cost

    rows = []
    for rname, robot, sname, checker, seed in iter_grid(args):
        row = {"robot": rname, "scene": sname, "seed": seed}
        for mode, res, simplify in (("dense", DENSE, True), ("certified", None, True),
                                    ("dense_raw", DENSE, False)):
            r = plan_once(rname, sname, planner="rrtc", sampler="uniform", budget_s=args.budget, seed=seed,
                          simplify=simplify, verify_resolution=res)
            row[mode] = {"status": r.status.value, "planning_time": r.planning_time,
                         "search_time": r.extra.get("search_time"),
                         "post_time": r.planning_time - float(r.extra.get("search_time") or 0.0),
                         "post_checks": r.extra.get("post_checks"), "checks": r.checks,
                         "waypoints": len(r.path), "length": path_cost(robot.space, r.path) if r.solved else None,
                         "message": r.message if not r.solved else ""}
            if mode != "certified" and r.solved:
                P = robot.space.normalize(np.asarray(r.path, dtype=float))
                t0 = time.perf_counter()
                certs = [checker.certify_motion(a, b) for a, b in zip(P[:-1], P[1:], strict=True)]
                row[mode]["certify_seconds"] = time.perf_counter() - t0
                row[mode]["certify_checks"] = sum(c.checks for c in certs)
                row[mode]["segments_not_certified"] = [
                    {"segment": i, "why": c.describe()} for i, c in enumerate(certs) if not c.ok]
        rows.append(row)
        d, c, w = row["dense"], row["certified"], row["dense_raw"]
        bad = len(d.get("segments_not_certified", []))
        bad_raw = len(w.get("segments_not_certified", []))
        print(f"{rname:6s} {sname:9s} seed {seed}: dense {d['status']} {d['planning_time']:.2f} s "
              f"(post {d['post_time']:.2f} s, {d['post_checks']} checks), {bad} segments not certified"
              f"{' (' + d['segments_not_certified'][0]['why'] + ')' if bad else ''} | certified "
              f"{c['status']} {c['planning_time']:.2f} s (post {c['post_time']:.2f} s, {c['post_checks']} checks)"
              f" | raw (dense) {w['status']}, {bad_raw} segments not certified", flush=True)

    def med(mode, key):
        xs = [x[mode][key] for x in rows if x[mode]["status"] == "solved"]
        return float(np.median(xs)) if xs else None

    summary = {"queries": len(rows)}
    for mode in ("dense", "certified", "dense_raw"):
        summary[mode] = {"solved": sum(x[mode]["status"] == "solved" for x in rows),
                         "planning_time_median": med(mode, "planning_time"), "post_time_median": med(mode, "post_time"),
                         "post_checks_median": med(mode, "post_checks"), "length_median": med(mode, "length")}
    for mode in ("dense", "dense_raw"):
        solved = [x for x in rows if x[mode]["status"] == "solved"]
        summary[f"{mode}_paths_not_certified"] = sum(bool(x[mode]["segments_not_certified"]) for x in solved)
        summary[f"{mode}_paths_colliding"] = sum(
            any(s["why"].startswith("collides") for s in x[mode]["segments_not_certified"]) for x in solved)
        summary[f"{mode}_not_certified_why"] = dict(Counter(
            s["why"].split(" ")[0] for x in solved for s in x[mode]["segments_not_certified"]))
    dense_solved = [x for x in rows if x["dense"]["status"] == "solved"]
    summary["certify_seconds_median"] = float(np.median([x["dense"]["certify_seconds"] for x in dense_solved])) \
        if dense_solved else None
    print("summary:", summary)
    save_benchmark(args.json, "bench_certify", {"budget_s": args.budget, "dense_resolution": DENSE, "rows": rows,
                                                "summary": summary})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
