"""Benchmark: time planned paths for a controller, stop mode against blend mode (pdmp.trajectory).

For every (robot, scene, seed) it plans the built-in query with uniform RRT-Connect (simplified, as a
deployment would), times the path both ways and records the trajectory durations, their ratio, whether
the blend fell back to stop, the seconds the timing itself took, the peak velocity and acceleration
over the limits (sampled every 5 ms), and which samples the exact checker refuses, with the deepest
penetration among them (states between the planner's checks, 0.01 rad apart, can graze at contact), and
whether the whole trajectory is certified free (:func:`pdmp.trajectory.certify_trajectory`). The blend
is timed twice: re-checked by certificates (the default since the seventeenth session) and, as
``blend_sampled``, by sampled states only (the check before it). Prints one line per path and a summary;
writes JSON.

    .venv/bin/python benchmarks/bench_timing.py --seeds 0 1 2 --json results/timing/timing.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from pdmp.bench.planners import add_grid_arguments, iter_grid, save_benchmark


def _deepest(robot, checker, Q) -> float:
    """The deepest penetration (m, >= 0) over states ``Q`` the checker refused (coal distances through
    pinocchio): how far between the planner's checks a state lies inside an obstacle."""
    import pinocchio as pin

    gm = checker.gmodel
    gd, data = pin.GeometryData(gm), robot.model.createData()
    worst = 0.0
    for q in Q:
        pin.computeDistances(robot.model, data, gm, gd, robot.to_pin(robot.space.normalize(q)))
        worst = max(worst, -min(r.min_distance for r in gd.distanceResults))
    return worst


class _SampledOnly:
    """The checker without certificates: the blend's re-check before the seventeenth session."""

    certifies_motions = False

    def __init__(self, checker) -> None:
        self.config, self.space, self._checker = checker.config, checker.space, checker

    def is_valid_batch(self, Q):
        return self._checker.is_valid_batch(Q)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_grid_arguments(ap, "bench_timing.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from pdmp.inprocess import plan_once
    from pdmp.trajectory import TimingConfig, certify_trajectory, time_parameterize

    rows = []
    for rname, robot, sname, checker, seed in iter_grid(args):
        r = plan_once(rname, sname, planner="rrtc", sampler="uniform", budget_s=args.budget, seed=seed,
                      simplify=True)
        if not r.solved:
            print(f"{rname:6s} {sname:9s} seed {seed}: {r.status.value}, skipped")
            continue
        row = {"robot": rname, "scene": sname, "seed": seed, "waypoints": len(r.path)}
        for mode in ("stop", "blend", "blend_sampled"):
            t0 = time.perf_counter()
            tr = time_parameterize(robot, r.path, TimingConfig(mode=mode.split("_")[0]),
                                   validator=_SampledOnly(checker) if mode == "blend_sampled" else checker)
            el = time.perf_counter() - t0
            proved, why = certify_trajectory(tr, checker)
            s = tr.sample(0.005)
            bad = ~np.asarray(checker.is_valid_batch(s["q"]), dtype=bool)
            row[mode] = {"mode_used": tr.mode, "note": tr.note, "duration_s": tr.duration, "timing_s": el,
                         "peak_velocity": float(np.max(np.abs(s["qd"]) / tr.limits.velocity)),
                         "peak_acceleration": float(np.max(np.abs(s["qdd"]) / tr.limits.acceleration)),
                         "samples_valid": bool(not bad.any()), "invalid_samples": int(bad.sum()),
                         "deepest_penetration_m": _deepest(robot, checker, s["q"][bad]),
                         "certified": proved, "not_certified_why": why}
        row["ratio"] = row["blend"]["duration_s"] / row["stop"]["duration_s"]
        rows.append(row)
        b, st = row["blend"], row["stop"]
        print(f"{rname:6s} {sname:9s} seed {seed}: {len(r.path):3d} waypoints  stop {st['duration_s']:6.2f} s  "
              f"blend {b['duration_s']:6.2f} s ({b['mode_used']}, x{row['ratio']:.2f})  timing "
              f"{st['timing_s'] * 1e3:.0f} / {b['timing_s'] * 1e3:.0f} ms  peak v {b['peak_velocity']:.3f} "
              f"a {b['peak_acceleration']:.3f}  invalid samples {st['invalid_samples']} / {b['invalid_samples']} "
              f"(deepest {max(st['deepest_penetration_m'], b['deepest_penetration_m']) * 1e6:.0f} um)  certified "
              f"{st['certified']} / {b['certified']} / sampled blend {row['blend_sampled']['certified']} "
              f"{row['blend_sampled']['not_certified_why']}")
    ratios = np.array([x["ratio"] for x in rows])
    blended = [x for x in rows if x["blend"]["mode_used"] == "blend"]
    summary = {
        "paths": len(rows), "blended": len(blended), "fell_back": len(rows) - len(blended),
        "ratio_median": float(np.median(ratios)) if len(rows) else None,
        "ratio_range": [float(ratios.min()), float(ratios.max())] if len(rows) else None,
        "blend_timing_s_median": float(np.median([x["blend"]["timing_s"] for x in rows])) if rows else None,
        "stop_timing_s_median": float(np.median([x["stop"]["timing_s"] for x in rows])) if rows else None,
        "peak_velocity_max": max((max(x["stop"]["peak_velocity"], x["blend"]["peak_velocity"]) for x in rows), default=None),
        "peak_acceleration_max": max((max(x["stop"]["peak_acceleration"], x["blend"]["peak_acceleration"])
                                      for x in rows), default=None),
        "all_samples_valid": all(x["stop"]["samples_valid"] and x["blend"]["samples_valid"] for x in rows),
        "deepest_penetration_m": max((max(x["stop"]["deepest_penetration_m"], x["blend"]["deepest_penetration_m"])
                                      for x in rows), default=None),
    }
    for mode in ("stop", "blend", "blend_sampled"):
        summary[f"{mode}_certified"] = sum(bool(x[mode]["certified"]) for x in rows)
        summary[f"{mode}_used_blend"] = sum(x[mode]["mode_used"] == "blend" for x in rows)
    summary["blend_sampled_timing_s_median"] = float(np.median([x["blend_sampled"]["timing_s"] for x in rows])) if rows else None
    print("summary:", summary)
    save_benchmark(args.json, "bench_timing", {"budget_s": args.budget, "rows": rows, "summary": summary})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
