"""Pool the RRT-Connect (or ``--planner``) runs of several ``pdmp bench planners`` JSON files: PDMP against uniform.

PDMP runs are never repeats of each other (the producer process decides which morphed samples a run
draws), so every PDMP run of every file is kept. Uniform runs are deterministic per seed, so a seed
seen in an earlier file is the same run and counted once. Unsolved runs count as the budget.

For each scene it prints and saves: runs and successes, the ratio PDMP / uniform of the mean time to
solution (over solved runs, as ``bench planners`` reports it, and with unsolved runs at the budget,
with a bootstrap 95 % interval), the ratio of medians with its interval, the runs over 3 s, and the
two-sided Fisher exact p of the success counts.

    .venv/bin/python scripts/pool_rrtc_runs.py A.json B.json C.json --json pooled.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from pdmp.bench.planners import write_json
from scipy.stats import bootstrap, fisher_exact


def load_runs(files: list[str], planner: str = "rrtc") -> tuple[dict[tuple[str, str], list[float]], float]:
    """``{(scene, sampler): [tts or nan]}`` over ``files``, uniform deduplicated by seed; and the budget."""
    runs: dict[tuple[str, str], list[float]] = {}
    seen: dict[tuple[str, str], set[int]] = {}
    budgets = set()
    for f in files:
        with open(f) as fh:
            d = json.load(fh)
        budgets.add(float(d["budget_s"]))
        for e in d["results"]:
            if e["planner"] != planner:
                continue
            key = (e["scene"], e["sampler"])
            for x in e["per_run"]:
                if e["sampler"] == "uniform":
                    if x["seed"] in seen.setdefault(key, set()):
                        continue
                    seen[key].add(x["seed"])
                runs.setdefault(key, []).append(x["time_to_solution"] if x["status"] == "solved" else np.nan)
    if len(budgets) != 1:
        raise SystemExit(f"the files have different budgets {sorted(budgets)}: not poolable")
    return runs, budgets.pop()


def _ratio_of(stat):
    def f(a, b, axis=-1):
        return stat(b, axis=axis) / stat(a, axis=axis)

    return f


def ratio_ci(a: np.ndarray, b: np.ndarray, stat, rng: np.random.Generator) -> list[float]:
    """Bootstrap 95 % interval (percentile, 5000 resamples) of ``stat(b) / stat(a)``: ``[low, high]``."""
    ci = bootstrap((a, b), _ratio_of(stat), n_resamples=5000, method="percentile", random_state=rng,
                   vectorized=True).confidence_interval
    return [float(ci.low), float(ci.high)]


def _fisher(p: np.ndarray, u: np.ndarray) -> float:
    """Two-sided Fisher exact p of the successes (finite times) of ``p`` against ``u``."""
    sp, su = int(np.isfinite(p).sum()), int(np.isfinite(u).sum())
    return float(fisher_exact([[sp, len(p) - sp], [su, len(u) - su]]).pvalue)


def pool(files: list[str], seed: int = 0, planner: str = "rrtc") -> dict:
    runs, budget = load_runs(files, planner)
    if not runs:
        raise SystemExit(f"no {planner} runs in {files}")
    rng = np.random.default_rng(seed)
    rows = []
    for scene in dict.fromkeys(s for s, _ in runs):
        u, p = np.array(runs[(scene, "uniform")]), np.array(runs[(scene, "pdmp")])
        uc, pc = np.where(np.isnan(u), budget, u), np.where(np.isnan(p), budget, p)
        ci = ratio_ci(uc, pc, np.mean, rng)
        cim = ratio_ci(uc, pc, np.median, rng)
        rows.append({
            "scene": scene, "runs_uniform": len(u), "runs_pdmp": len(p),
            "solved_uniform": int(np.isfinite(u).sum()), "solved_pdmp": int(np.isfinite(p).sum()),
            "mean_solved_uniform": float(np.nanmean(u)), "mean_solved_pdmp": float(np.nanmean(p)),
            "ratio_mean_solved": float(np.nanmean(p) / np.nanmean(u)),
            "ratio_mean_budget_for_unsolved": float(pc.mean() / uc.mean()),
            "ratio_mean_ci95": ci,
            "median_uniform": float(np.median(uc)), "median_pdmp": float(np.median(pc)),
            "ratio_median": float(np.median(pc) / np.median(uc)),
            "ratio_median_ci95": cim,
            "pdmp_runs_over_3s": int((pc > 3).sum()), "uniform_runs_over_3s": int((uc > 3).sum()),
            "success_fisher_p": _fisher(p, u),
        })
    return {"analysis": f"pooled PDMP vs uniform {planner}", "planner": planner, "files": files, "budget_s": budget,
            "note": "uniform runs deduplicated by seed (deterministic); every PDMP run kept",
            "bootstrap": "percentile, 5000 resamples, unsolved runs counted as the budget", "rows": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="bench planners JSON files (same robot and budget)")
    ap.add_argument("--planner", default="rrtc", help="which planner's runs to pool (default rrtc; e.g. rrtstar)")
    ap.add_argument("--json", default="pooled_rrtc.json")
    args = ap.parse_args()
    out = pool(args.files, planner=args.planner)
    for r in out["rows"]:
        print(f"{r['scene']:9s} runs pdmp/uniform {r['runs_pdmp']}/{r['runs_uniform']}  solved "
              f"{r['solved_pdmp']}/{r['solved_uniform']}  mean ratio (solved) {r['ratio_mean_solved']:.2f}, "
              f"(unsolved = budget) {r['ratio_mean_budget_for_unsolved']:.2f} "
              f"[{r['ratio_mean_ci95'][0]:.2f}, {r['ratio_mean_ci95'][1]:.2f}]  median {r['median_pdmp']:.2f} / "
              f"{r['median_uniform']:.2f} s = {r['ratio_median']:.2f} "
              f"[{r['ratio_median_ci95'][0]:.2f}, {r['ratio_median_ci95'][1]:.2f}]  runs > 3 s "
              f"{r['pdmp_runs_over_3s']} / {r['uniform_runs_over_3s']}  success Fisher p {r['success_fisher_p']:.2f}")
    print(f"wrote {write_json(args.json, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
