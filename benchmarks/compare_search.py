"""Compare ``bench_search.py`` runs of two code versions, interleaved: the best of N per query.

This VM's speed drifts by tens of percent within minutes (identical searches ran 0.4-1.6x as fast in
two runs ten minutes apart), so one run of each version compares the machine as much as the code.
Run the two versions in turn, N times each (base, new, base, new, ...), then give the files here: for
every query (robot, scene, seed, planner) it checks that every run made the same search (status,
iterations, path digest), takes each version's fastest planning time over its N runs, and reports the
ratio new / base per query and in total, per robot and planner. Prints and writes JSON.

    # BASE: a worktree of the older commit, with this bench_search.py copied into its benchmarks/
    for r in 1 2 3; do
        (cd $BASE && PYTHONPATH=$BASE/shared:$BASE $REPO/.venv/bin/python benchmarks/bench_search.py --json $REPO/base_$r.json)
        .venv/bin/python benchmarks/bench_search.py --json new_$r.json
    done
    .venv/bin/python benchmarks/compare_search.py --base base_*.json --new new_*.json --json compare.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

_SAME = ("status", "iterations", "digest")


def _rows(path: str) -> dict:
    with open(path) as f:
        return {(x["robot"], x["scene"], x["seed"], x["planner"]): x for x in json.load(f)["rows"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", nargs="+", required=True)
    ap.add_argument("--new", nargs="+", required=True)
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    base, new = [_rows(p) for p in args.base], [_rows(p) for p in args.new]
    keys = sorted(set.intersection(*(set(r) for r in base + new)))
    differ = [k for k in keys if any(r[k][f] != base[0][k][f] for r in base + new for f in _SAME)]
    if differ:
        print(f"{len(differ)} queries made different searches, e.g. {differ[0]}: not comparable", file=sys.stderr)
        return 1
    queries, groups = [], {}
    for k in keys:
        tb = min(r[k]["planning_time"] for r in base)
        tn = min(r[k]["planning_time"] for r in new)
        queries.append({"robot": k[0], "scene": k[1], "seed": k[2], "planner": k[3], "base": tb, "new": tn,
                        "ratio": tn / max(tb, 1e-9), "iterations": base[0][k]["iterations"]})
        groups.setdefault((k[0], k[3]), []).append(queries[-1])
    summary = []
    for (robot, planner), qs in sorted(groups.items()):
        r = [q["ratio"] for q in qs]
        tb, tn = sum(q["base"] for q in qs), sum(q["new"] for q in qs)
        summary.append({"robot": robot, "planner": planner, "queries": len(qs), "ratio_median": float(np.median(r)),
                        "ratio_min": float(min(r)), "ratio_max": float(max(r)), "base_total_s": tb, "new_total_s": tn,
                        "total_ratio": tn / tb})
        s = summary[-1]
        print(f"{robot:6s} {planner:11s} {len(qs)} identical searches, best of {len(base)} / {len(new)} runs: "
              f"ratio median {s['ratio_median']:.3f} ({s['ratio_min']:.2f}-{s['ratio_max']:.2f}), "
              f"total {tb:.2f} -> {tn:.2f} s ({s['total_ratio']:.3f})")
    out = {"benchmark": "compare_search", "base": args.base, "new": args.new, "summary": summary, "queries": queries}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
