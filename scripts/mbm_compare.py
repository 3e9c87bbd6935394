"""Compare ``pdmp bench mbm`` runs problem by problem against a uniform run of the same problems.

For each set: solved counts, set medians and p95, the median of the per-problem PDMP / uniform time
ratios (and on how many problems PDMP was faster), the median ratio of validity checks, the median
time per check of each, the median map time and the morphed share of the samples drawn. The time per
check separates "more work" (the sample distribution: more checks) from "dearer work" (the same
checks taking longer, e.g. a producer disturbing the planner).

    .venv/bin/python scripts/mbm_compare.py results/mbm/session7/uniform-rrtc-all.json \
        results/mbm/session7/pdmp-rrtc-all.json results/mbm/session7/delivery-ab/*.json
"""
from __future__ import annotations

import json
import sys

import numpy as np


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        raise SystemExit(__doc__)
    with open(argv[0]) as f:
        U = json.load(f)
    for pf in argv[1:]:
        compare(U, pf)
    return 0


def compare(U: dict, pf: str) -> None:
    """Print one PDMP run ``pf`` against the uniform result ``U``, set by set."""
    with open(pf) as f:
        P = json.load(f)
    print(f"{pf.split('/')[-1]}  wall {P['wall_seconds']:.0f} s  delivery {P.get('delivery')}")
    uniform_sets = {s["set"]: s for s in U["sets"]}
    for sp in P["sets"]:
        su = uniform_sets[sp["set"]]
        up = {r["problem"]: r for r in su["per_problem"]}
        rt, rc, cp, cu, ms = [], [], [], [], []
        faster = 0
        for r in sp["per_problem"]:
            u = up.get(r["problem"])
            n = r.get("samples_morphed", 0) + r.get("samples_prior", 0)
            if r.get("valid") and n:
                ms.append(r["samples_morphed"] / n)
            if not (u and r.get("solved") and u.get("solved")):
                continue
            rt.append(r["time_to_solution"] / u["time_to_solution"])
            rc.append(r["checks"] / u["checks"])
            cp.append(r["time_to_solution"] / r["checks"])
            cu.append(u["time_to_solution"] / u["checks"])
            faster += r["time_to_solution"] < u["time_to_solution"]
        t, tu = sp["time_to_solution"], su["time_to_solution"]
        print(f"  {sp['set']:16s} solved {sp['solved']}/{sp['valid']} (uniform {su['solved']}/{su['valid']})  "
              f"median {t['median']:.4f} vs {tu['median']:.4f} s  p95 {t['p95']:.3f} vs {tu['p95']:.3f} s  "
              f"per-problem ratio median {np.median(rt):.3f} (faster on {faster}/{len(rt)})  "
              f"checks ratio {np.median(rc):.3f}  us/check {1e6 * np.median(cp):.1f} vs {1e6 * np.median(cu):.1f}  "
              f"map median {sp['map_seconds']['median']:.2f} s  morphed share median {np.median(ms):.2f} "
              f"(>= 0.9 on {sum(m >= 0.9 for m in ms)}/{len(ms)})")


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
