"""Compare one sampler's runs in two sets of ``pdmp bench planners`` JSON files: B against A.

Made for "the distributed mode costs the planner nothing" (issue 6): A holds in-process batches, B the
same command with ``--transport zenoh`` (same seeds, so the same queries and prior streams). PDMP runs
are never repeats of each other, so every run of every file is kept. Unsolved runs count as the budget.

For each (scene, planner) it prints and saves: runs and successes in A and B; B / A of the mean and of
the median time to solution, and of the median iterations per second, each with a bootstrap 95 %
interval; and the mean per-run morphed share in each set.

    .venv/bin/python scripts/compare_transports.py --a IN1.json IN2.json --b Z1.json Z2.json \
        --planners rrtstar,lazyprmstar --json compare.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from pdmp.bench.planners import write_json
from pool_rrtc_runs import ratio_ci


def load(files: list[str], sampler: str) -> tuple[dict[tuple[str, str], list[dict]], float]:
    """``{(scene, planner): [per-run dict]}`` of ``sampler``'s runs over ``files``; and their one budget."""
    runs: dict[tuple[str, str], list[dict]] = {}
    budgets = set()
    for f in files:
        with open(f) as fh:
            d = json.load(fh)
        budgets.add(float(d["budget_s"]))
        for e in d["results"]:
            if e["sampler"] == sampler:
                runs.setdefault((e["scene"], e["planner"]), []).extend(e["per_run"])
    if len(budgets) != 1:
        raise SystemExit(f"{files}: the files have different budgets {sorted(budgets)}: not comparable")
    return runs, budgets.pop()


def _tts(runs: list[dict], budget: float) -> np.ndarray:
    return np.array([x["time_to_solution"] if x["status"] == "solved" else budget for x in runs], dtype=float)


def _morphed_share(runs: list[dict]) -> float:
    s = [x["morphed"] / (x["morphed"] + x["prior"]) for x in runs if x["morphed"] + x["prior"] > 0]
    return float(np.mean(s)) if s else float("nan")


def compare(a_files: list[str], b_files: list[str], planners: list[str] | None = None, sampler: str = "pdmp",
            seed: int = 0) -> dict:
    a, budget_a = load(a_files, sampler)
    b, budget_b = load(b_files, sampler)
    if budget_a != budget_b:
        raise SystemExit(f"budgets differ: A {budget_a:g} s, B {budget_b:g} s")
    rng = np.random.default_rng(seed)
    rows = []
    for key in a:
        scene, planner = key
        if key not in b or (planners and planner not in planners):
            continue
        ta, tb = _tts(a[key], budget_a), _tts(b[key], budget_a)
        ia = np.array([x["iterations_per_s"] for x in a[key]], dtype=float)
        ib = np.array([x["iterations_per_s"] for x in b[key]], dtype=float)
        ci, cim, cii = ratio_ci(ta, tb, np.mean, rng), ratio_ci(ta, tb, np.median, rng), ratio_ci(ia, ib, np.median, rng)
        rows.append({
            "scene": scene, "planner": planner, "runs_a": len(ta), "runs_b": len(tb),
            "solved_a": int(sum(x["status"] == "solved" for x in a[key])),
            "solved_b": int(sum(x["status"] == "solved" for x in b[key])),
            "mean_a": float(ta.mean()), "mean_b": float(tb.mean()),
            "ratio_mean": float(tb.mean() / ta.mean()), "ratio_mean_ci95": ci,
            "median_a": float(np.median(ta)), "median_b": float(np.median(tb)),
            "ratio_median": float(np.median(tb) / np.median(ta)), "ratio_median_ci95": cim,
            "ratio_median_it_per_s": float(np.median(ib) / np.median(ia)),
            "ratio_median_it_per_s_ci95": cii,
            "morphed_share_a": _morphed_share(a[key]), "morphed_share_b": _morphed_share(b[key]),
        })
    if not rows:
        raise SystemExit(f"no (scene, planner) with {sampler} runs in both sets")
    return {"analysis": f"{sampler} runs, B / A", "sampler": sampler, "a": a_files, "b": b_files, "budget_s": budget_a,
            "bootstrap": "percentile, 5000 resamples, unsolved runs counted as the budget", "rows": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", nargs="+", required=True, help="baseline bench planners JSON files (e.g. in-process)")
    ap.add_argument("--b", nargs="+", required=True, help="compared files (e.g. --transport zenoh)")
    ap.add_argument("--planners", default=None, help="comma-separated planners (default: every one in both sets)")
    ap.add_argument("--sampler", default="pdmp", help="whose runs to compare (default pdmp)")
    ap.add_argument("--json", default="compare_transports.json")
    args = ap.parse_args()
    planners = args.planners.split(",") if args.planners else None
    out = compare(args.a, args.b, planners, args.sampler)
    for r in out["rows"]:
        print(f"{r['scene']:9s} {r['planner']:12s} solved A {r['solved_a']}/{r['runs_a']} B {r['solved_b']}/{r['runs_b']}  "
              f"mean {r['mean_b']:.2f} / {r['mean_a']:.2f} s = {r['ratio_mean']:.2f} "
              f"[{r['ratio_mean_ci95'][0]:.2f}, {r['ratio_mean_ci95'][1]:.2f}]  median {r['ratio_median']:.2f} "
              f"[{r['ratio_median_ci95'][0]:.2f}, {r['ratio_median_ci95'][1]:.2f}]  it/s {r['ratio_median_it_per_s']:.3f} "
              f"[{r['ratio_median_it_per_s_ci95'][0]:.3f}, {r['ratio_median_it_per_s_ci95'][1]:.3f}]  morphed "
              f"{r['morphed_share_a']:.2f} / {r['morphed_share_b']:.2f}")
    print(f"wrote {write_json(args.json, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
