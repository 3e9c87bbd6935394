"""Does the *distribution* of a sampler help our RRT-Connect? Pre-drawn sample pools, no producer.

Each variant draws a pool of samples once (outside the timed planning) and the planner pops from it
in a per-run shuffled order, so only where the samples lie differs between variants -- not the cost
of making them, nor a producer competing for the CPU:

- ``uniform``: the uniform prior over the joint box;
- ``free``: uniform samples kept when the *exact* checker finds them collision free (an oracle: the
  best a perfect map could do by rejection);
- ``mapfree``: uniform samples kept when the learned map predicts every body point free (logit < 0);
- ``morph`` / ``morph+FIELD=VALUE+...``: the morph (paper eq. 5) of uniform samples with
  ``MorphConfig`` defaults or the given overrides (epsilon 0: every sample morphed).

With ``--fresh-pools`` every run draws its own pool, so the runs are independent draws of the sampler;
by default one pool per variant is shared by its runs (cheaper, but then a variant's runs are not
independent, and a lucky or unlucky pool moves all of them).

Prints per variant the pool's exact feasible share and the planner's successes and median time to
solution, and writes JSON. Used to find why PDMP-RRT-Connect was slower than uniform (docs/results.md).

    .venv/bin/python scripts/sampler_pool_study.py --robot jaco --scenes divider,lab \\
        --variants uniform,free,mapfree,morph,morph+softplus_shift=-3 --runs 6 --budget 8 --json out.json

With ``--problems DIR`` the queries are MotionBenchMaker problems (Panda, every set folder under DIR, the
first ``--limit`` of each) instead of built-in scenes, each with its own cached map (``--map-epochs``, 10 as
in the recorded ``bench mbm`` runs, so the cache is hit); a summary per set gives, per variant, the median
over problems of the per-problem median time and the median per-problem ratio to ``uniform``:

    .venv/bin/python scripts/sampler_pool_study.py --problems ../shared/benchmarks/mbm-panda --limit 30 \\
        --variants uniform,free,mapfree,morph --runs 5 --budget 10 --pool 3000 --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
import torch
from pdmp.bench.planners import command_line, machine_info, write_json
from pdmp.collision import CollisionChecker
from pdmp.inprocess import resolve_query
from pdmp.maps import learn_or_load_map
from pdmp.morph import MorphConfig, Morpher
from pdmp.planners import default_config, make_planner
from pdmp.robots import load_robot
from pdmp.scenes.builtin import get_scene
from pdmp.types import SampleSource


class PoolSampler:
    """:class:`pdmp.types.Sampler` over a fixed pool, in a seeded shuffled order (cycling)."""

    def __init__(self, Q: np.ndarray, src: np.ndarray, seed: int) -> None:
        order = np.random.default_rng(seed).permutation(len(Q))
        self.Q, self.src, self.i, self.dof = Q[order], src[order], 0, Q.shape[1]

    def sample(self) -> tuple[np.ndarray, SampleSource]:
        i = self.i % len(self.Q)
        self.i += 1
        return self.Q[i].copy(), SampleSource(int(self.src[i]))


def morph_config(spec: str) -> MorphConfig:
    """``morph+steps=10+softplus_shift=-3`` -> MorphConfig(epsilon=0, steps=10, softplus_shift=-3)."""
    kw: dict = {"epsilon": 0.0}
    fields = {f.name: f for f in dataclasses.fields(MorphConfig)}
    for part in spec.split("+")[1:]:
        k, v = part.split("=")
        if k not in fields:
            raise SystemExit(f"unknown MorphConfig field {k!r}")
        default = getattr(MorphConfig(), k)
        kw[k] = None if v == "None" else (int(v) if default is None or type(default) is int else type(default)(v))
    return MorphConfig(**kw)


def max_logit(morpher: Morpher, net, Q: np.ndarray) -> np.ndarray:
    """``(B, dof)`` -> ``(B,)`` the largest map log-odds over each configuration's body points."""
    with torch.no_grad():
        X = morpher.kin.body_points(torch.as_tensor(Q, dtype=morpher.dtype))
        return net.logits(X.reshape(-1, 3).float()).reshape(X.shape[0], -1).amax(1).numpy()


def pool(variant: str, robot, checker, net, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    sp = robot.space
    if variant == "uniform":
        return sp.sample_uniform(rng, n), np.zeros(n, np.uint8)
    if variant == "free":
        Q = sp.sample_uniform(rng, 4 * n)
        Q = Q[np.asarray(checker.is_valid_batch(Q), bool)][:n]
        return Q, np.zeros(len(Q), np.uint8)
    m = Morpher(robot, net, config=morph_config(variant))
    if variant == "mapfree":
        Q = sp.sample_uniform(rng, 4 * n)
        Q = Q[max_logit(m, net, Q) < 0][:n]
        return Q, np.zeros(len(Q), np.uint8)
    return m.sample(n, rng)


def study(label: str, variants: list[str], robot, checker, net, start, goal, args) -> list[dict]:
    """Every variant's pool for one query, and ``args.runs`` timed plans from it; one row per variant."""
    rows = []
    for variant in variants:
        t0 = time.perf_counter()
        Q, src = pool(variant, robot, checker, net, args.pool, np.random.default_rng(args.pool_seed))
        feasible = float(np.mean(checker.is_valid_batch(Q[:3000])))
        pool_s = time.perf_counter() - t0
        times, iters, checks = [], [], []
        over = {"stop_on_first": True} if args.planner == "rrtstar" else {}  # Table 2: first solution
        for k in range(args.runs):
            if args.fresh_pools and k > 0:
                Q, src = pool(variant, robot, checker, net, args.pool, np.random.default_rng(args.pool_seed + k))
            pl = make_planner(args.planner, checker, PoolSampler(Q, src, k),
                              default_config(args.planner, seed=k, simplify=False, **over))
            r = pl.plan(start, goal, args.budget)
            times.append(r.time_to_solution if r.solved else float("inf"))
            iters.append(r.iterations)
            checks.append(r.checks)
        tt = np.array(times)
        row = {"scene": label, "variant": variant, "pool_feasible": feasible, "pool_seconds": pool_s,
               "pool_size": len(Q), "solved": int(np.isfinite(tt).sum()), "runs": args.runs,
               "median_time": float(np.median(tt)), "times": [None if not np.isfinite(t) else float(t) for t in tt],
               "mean_iterations": float(np.mean(iters)), "median_checks": float(np.median(checks))}
        rows.append(row)
        print(f"{label:22s} {variant:34s} feasible {feasible:.2f}  solved {row['solved']}/{args.runs}  "
              f"median {row['median_time']:.3f} s  iterations {row['mean_iterations']:.0f}  "
              f"median checks {row['median_checks']:.0f}", flush=True)
    return rows


def _time(t: float | None) -> float:
    """A median time as saved: None (JSON null) is an unsolved median run, infinity."""
    return float("inf") if t is None else float(t)


def summarize_sets(rows: list[dict], variants: list[str]) -> list[dict]:
    """Per MBM set and variant: the median over problems of the per-problem median time, and the median
    per-problem ratio of that time to ``uniform``'s (when ``uniform`` is a variant)."""
    out = []
    for set_name in sorted({r["scene"].split("/")[0] for r in rows}):
        mine = [r for r in rows if r["scene"].split("/")[0] == set_name]
        by = {(r["scene"], r["variant"]): r for r in mine}
        probs = sorted({r["scene"] for r in mine})
        for v in variants:
            med = np.array([_time(by[(p, v)]["median_time"]) for p in probs])
            entry = {"set": set_name, "variant": v, "problems": len(probs),
                     "median_time": float(np.median(med)),
                     "solved_runs": int(sum(by[(p, v)]["solved"] for p in probs)),
                     "runs": int(sum(by[(p, v)]["runs"] for p in probs)),
                     "median_checks": float(np.median([by[(p, v)]["median_checks"] for p in probs]))}
            if "uniform" in variants:
                uni = np.array([_time(by[(p, "uniform")]["median_time"]) for p in probs])
                both = np.isfinite(med) | np.isfinite(uni)  # a median run unsolved by both says nothing
                with np.errstate(divide="ignore", invalid="ignore"):
                    ratio = med[both] / uni[both]  # unsolved (inf) against solved: inf or 0
                entry["median_ratio_to_uniform"] = float(np.median(ratio))
                entry["faster_than_uniform"] = int(np.sum(ratio < 1))
                entry["compared"] = int(both.sum())
            out.append(entry)
            print(f"{set_name:16s} {v:34s} median {entry['median_time']:.4f} s  "
                  f"ratio {entry.get('median_ratio_to_uniform', float('nan')):.3f}  "
                  f"faster on {entry.get('faster_than_uniform', '-')}/{entry.get('compared', len(probs))}  "
                  f"median checks {entry['median_checks']:.0f}  solved runs {entry['solved_runs']}/{entry['runs']}",
                  flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="jaco")
    ap.add_argument("--scenes", default="divider,cupboard,lab")
    ap.add_argument("--variants", default="uniform,free,mapfree,morph")
    ap.add_argument("--planner", default="rrtc")
    ap.add_argument("--runs", type=int, default=6)
    ap.add_argument("--budget", type=float, default=8.0)
    ap.add_argument("--pool", type=int, default=30000)
    ap.add_argument("--pool-seed", type=int, default=123, help="seed of the pool (default 123, as the recorded studies)")
    ap.add_argument("--fresh-pools", action="store_true",
                    help="draw a new pool for every run (seed pool-seed + run), so runs are independent draws of the "
                         "sampler; default: one pool per variant, shared by its runs")
    ap.add_argument("--problems", default=None,
                    help="MotionBenchMaker folder of set folders: plan its problems (Panda) instead of --scenes")
    ap.add_argument("--limit", type=int, default=None, help="with --problems: the first N problems of each set")
    ap.add_argument("--map-epochs", type=int, default=10, help="with --problems: the maps' epochs (cache key)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--summarize", default=None, metavar="JSON",
                    help="print (and with --json write) the per-set summary of a saved --problems study; runs nothing")
    args = ap.parse_args()
    if args.summarize:
        with open(args.summarize) as f:
            saved = json.load(f)
        saved["sets"] = summarize_sets(saved["rows"], list(dict.fromkeys(r["variant"] for r in saved["rows"])))
        if args.json:
            write_json(args.json, saved)
        return 0
    torch.set_num_threads(1)
    robot = None if args.problems else load_robot(args.robot)
    out = {"command": command_line(), "machine": machine_info(), "rows": []}
    variants = args.variants.split(",")
    if args.problems:
        from pdmp.occupancy import OccupancyConfig
        from pdmp.scenes.moveit import iter_problem_sets

        robot = load_robot("panda")
        ocfg = OccupancyConfig(epochs=args.map_epochs)
        for _set, probs in iter_problem_sets(args.problems, robot):
            for prob in probs[: args.limit] if args.limit else probs:
                checker = CollisionChecker(robot, prob.scene)
                if not (checker.is_valid(prob.start) and checker.is_valid(prob.goal)):
                    continue
                net, meta = learn_or_load_map(prob.scene, config=ocfg, progress=False)
                if not meta.get("cached"):
                    print(f"{prob.name}: map learned afresh ({meta.get('seconds', 0):.1f} s)", flush=True)
                out["rows"] += study(prob.name, variants, robot, checker, net, prob.start, prob.goal, args)
        out["sets"] = summarize_sets(out["rows"], variants)
    else:
        for sn in args.scenes.split(","):
            scene = get_scene(sn, robot.name)
            checker = CollisionChecker(robot, scene)
            net, _ = learn_or_load_map(scene, progress=False)
            start, goal = resolve_query(scene, robot, checker)
            out["rows"] += study(sn, variants, robot, checker, net, start, goal, args)
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
