"""Throughput of the batched FK and the morph (configurations per second), printed and saved as JSON.

    .venv/bin/python benchmarks/bench_morph_throughput.py --robot panda --threads 1 --json out/morph.json

Measures, for each batch size: FK (body points), the closed-form pullback J^T g, one cost+gradient
evaluation, ``Morpher.morph`` (T steps) and ``Morpher.sample`` (with the epsilon-mixture), on a
randomly initialised :class:`pdmp.occupancy.OccupancyNet` (the cost does not depend on the weights'
values). ``--autograd`` also times the autograd path through the net for comparison. Each figure is
the best of ``--repeats`` timed runs after a warm-up (the machine is shared); with one CPU thread
``morph_cpu_time`` also gives the morph's rate in this thread's CPU time.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch
from pdmp.kinematics import KinematicsConfig, TorchKinematics
from pdmp.morph import MorphConfig, Morpher
from pdmp.occupancy import OccupancyNet
from pdmp.robots import load_robot


def best_time(fn, repeats: int, clock=time.perf_counter) -> float:
    fn()
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    best = float("inf")
    for _ in range(repeats):
        t = clock()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        best = min(best, clock() - t)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="panda")
    ap.add_argument("--device", default="cpu", help="cpu | cuda | auto")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    ap.add_argument("--batches", default="1024,4096", help="comma-separated batch sizes")
    ap.add_argument("--hidden", default="64,64,64", help="hidden widths of the tanh MLP")
    ap.add_argument("--steps", type=int, default=MorphConfig.steps)
    ap.add_argument("--points-per-link", type=int, default=KinematicsConfig.points_per_link)
    ap.add_argument("--stencil", action="store_true", help="the authors' 6-point stencil instead of mesh points")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--autograd", action="store_true", help="also time the autograd path through the net")
    ap.add_argument("--json", default="out/bench_morph_throughput.json")
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    robot = load_robot(args.robot)
    hidden = tuple(int(h) for h in args.hidden.split(","))
    kcfg = KinematicsConfig(points="stencil" if args.stencil else "mesh", points_per_link=args.points_per_link)
    mcfg = MorphConfig(device=args.device, steps=args.steps)
    kin = TorchKinematics(robot, device=args.device, config=kcfg)
    net = OccupancyNet([-1.2, -1.2, -0.5], [1.2, 1.2, 1.6], hidden=hidden)
    morpher = Morpher(robot, net, kin, mcfg)
    slow = Morpher(robot, net, kin, MorphConfig(device=args.device, steps=args.steps, analytic=False))
    rng = np.random.default_rng(0)
    results = []
    for B in (int(b) for b in args.batches.split(",")):
        Q = torch.as_tensor(robot.space.sample_uniform(rng, B), dtype=torch.float32, device=kin.device)
        with torch.no_grad():
            st = kin.forward(Q)
            G = torch.randn_like(st.points)
            t_fk = best_time(lambda: kin.forward(Q), args.repeats)  # noqa: B023
            t_pb = best_time(lambda: kin.pullback(st, G), args.repeats)  # noqa: B023
        t_grad = best_time(lambda: morpher.grad(Q), args.repeats)  # noqa: B023
        t_morph = best_time(lambda: morpher.morph(Q), args.repeats)  # noqa: B023
        t_sample = best_time(lambda: morpher.sample(B, rng), args.repeats)  # noqa: B023
        # CPU time of this thread: with one torch thread the kernels run here, so this is the cost on
        # one core without the time other processes on a shared machine took from it
        t_cpu = best_time(lambda: morpher.morph(Q), args.repeats, time.thread_time)  # noqa: B023
        row = {
            "batch": B,
            "fk_configs_per_s": B / t_fk,
            "pullback_configs_per_s": B / t_pb,
            "grad_configs_per_s": B / t_grad,
            "morph_configs_per_s": B / t_morph,
            "sample_configs_per_s": B / t_sample,
        }
        if args.threads == 1 and kin.device.type == "cpu":
            row["morph_cpu_time_configs_per_s"] = B / t_cpu
        if args.autograd:
            row["morph_autograd_configs_per_s"] = B / best_time(lambda: slow.morph(Q), args.repeats)  # noqa: B023
        results.append(row)
        print(f"B={B:6d}  " + "  ".join(f"{k.replace('_configs_per_s', '')}={v:,.0f}/s"
                                        for k, v in row.items() if k != "batch"))
    out = {
        "robot": args.robot,
        "device": str(kin.device),
        "gpu": torch.cuda.get_device_name(0) if kin.device.type == "cuda" else None,
        "torch_threads": args.threads,
        "torch": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
        "hidden": list(hidden),
        "steps": args.steps,
        "eta": mcfg.eta,
        "epsilon": mcfg.epsilon,
        "body_points": kin.n_points,
        "point_mode": kcfg.points,
        "results": results,
        "best_morph_configs_per_s": max(r["morph_configs_per_s"] for r in results),
    }
    print(f"{args.robot}: {kin.n_points} body points, {args.steps} steps, MLP 3->{hidden}->1 on {kin.device} "
          f"({args.threads} thread(s)): best morph {out['best_morph_configs_per_s']:,.0f} configs/s")
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
