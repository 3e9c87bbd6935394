"""What the in-process producer costs the planner, taken apart: the machine, or our receive path?

Issue 4 bounds the producer's cost at 10 % of the planner's iterations per second. The process
producer meets it on divider and stays undecided on cupboard (0.925, 95 % 0.882-0.971), while the
planner thread keeps 98 % of its core. This script runs the same paired (ABBA) measurement as
``pdmp.inprocess.producer_overhead`` with *neighbours* that share the machine but send the planner
nothing, next to the real producer:

- ``spin``: a spawned process running a pure-Python loop flat out (a CPU-bound neighbour, no SIMD);
- ``morph``: a spawned process morphing batches with the scene's map flat out and discarding them
  (the producer's arithmetic without its transfer, decode and push);
- ``morph@R``: the same, held to ``R`` morphed samples per second (``--rate``; the real producer's
  push rate while planning, so its duty cycle);
- ``process`` / ``process-thread``: the real :class:`pdmp.bucket.ProcessBucketProducer`, delivering
  its batches through the bucket's feeder in the planner's thread (``delivery="pull"``, the
  default) or through a drain thread (``delivery="thread"``, the default before the seventh session).

If a neighbour that sends nothing costs what the producer costs, the loss is the machine (two busy
processes on two cores sharing caches, memory bandwidth and clocks), not the producer's design.

``--compare-deliveries`` pairs the two deliveries against each other instead (ABBA, the same search):
each run spawns its producer, waits for its first batch, plans, and stops it, so the other
delivery's idle drain thread is not in the process while one is measured.

    .venv/bin/python scripts/overhead_interference.py --scene cupboard --repeats 20 \
        --json results/experiments/overhead-interference-cupboard.json
"""
from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import time

import numpy as np

log = logging.getLogger("overhead_interference")


def _neighbour_main(kind: str, robot_name: str, map_bytes: bytes, rate: float, batch: int, ready, run_ev,
                    stop_ev, count) -> None:
    """Spawned neighbour: ``spin`` or ``morph`` while ``run_ev`` is set, until ``stop_ev``."""
    morpher = None
    if kind == "morph":
        import torch
        from pdmp.morph import Morpher
        from pdmp.occupancy import map_from_bytes
        from pdmp.robots import load_robot

        torch.set_num_threads(1)  # as the producer's worker
        morpher = Morpher(load_robot(robot_name), map_from_bytes(map_bytes)[0])
        rng = np.random.default_rng(0)
        morpher.sample(batch, rng)  # warm
    ready.set()
    t_last = time.perf_counter()
    while not stop_ev.is_set():
        if not run_ev.wait(0.05):
            t_last = time.perf_counter()
            continue
        if morpher is None:
            x = 0
            for i in range(200_000):
                x += i
            with count.get_lock():
                count.value += 1
            continue
        morpher.sample(batch, rng)
        with count.get_lock():
            count.value += batch
        if rate > 0:  # hold the rate: sleep off the rest of this batch's time slot
            t_last += batch / rate
            pause = t_last - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
            else:
                t_last = time.perf_counter()


class Neighbour:
    """A producer stand-in for ``producer_overhead(producer_factory=...)`` that pushes nothing useful.

    ``start`` spawns the process and waits until it is ready, then pushes one prior row so the
    harness's warm-up wait ends (every run clears the bucket first); ``pause`` / ``resume`` gate the
    work; ``produced`` counts morphed samples (``spin``: loop blocks), so the harness's validity check
    reads "it worked while the planner ran"."""

    def __init__(self, bucket, kind: str, robot_name: str, map_bytes: bytes, rate: float = 0.0,
                 batch: int = 400) -> None:
        ctx = mp.get_context("spawn")  # zenoh-free here, but torch and pinocchio do not like fork either
        self.bucket = bucket
        self._ready, self._run, self._stop = ctx.Event(), ctx.Event(), ctx.Event()
        self._count = ctx.Value("q", 0)
        self._proc = ctx.Process(target=_neighbour_main, daemon=True, name=f"neighbour-{kind}",
                                 args=(kind, robot_name, map_bytes, rate, batch, self._ready, self._run,
                                       self._stop, self._count))

    @property
    def produced(self) -> int:
        return int(self._count.value)

    def start(self) -> Neighbour:
        self._proc.start()
        if not self._ready.wait(120.0):
            raise RuntimeError("neighbour process did not start within 120 s")
        self._run.set()
        self.bucket.push_batch(self.bucket.space.sample_uniform(np.random.default_rng(0), 1))
        return self

    def pause(self) -> None:
        self._run.clear()

    def resume(self) -> None:
        self._run.set()

    def stop(self) -> None:
        self._stop.set()
        self._run.set()
        self._proc.join(10.0)
        if self._proc.is_alive():
            self._proc.terminate()


def real_producer(bucket, robot_name: str, net, delivery: str, seed: int = 0):
    """The in-process producer as :class:`pdmp.inprocess.InProcessPDMP` wires it (batch 400, one worker,
    one torch thread, low water), with ``delivery`` named."""
    from pdmp.inprocess import InProcessConfig, process_producer

    return process_producer(bucket, robot_name, net, InProcessConfig(seed=seed, delivery=delivery))


def compare_deliveries(robot, scene, net, repeats: int, iterations: int, seed: int = 0) -> dict:
    """Planner iterations/s with a pull-delivery producer against a thread-delivery one, ABBA-paired."""
    from pdmp.bucket import Bucket
    from pdmp.collision import CollisionChecker
    from pdmp.inprocess import _PopThenUniform, paired_ratio_verdict, resolve_query
    from pdmp.planners import RRTStar, RRTStarConfig

    checker = CollisionChecker(robot, scene)
    start, goal = resolve_query(scene, robot, checker, seed=seed, use_scene=False)
    rates: dict[str, list[float]] = {"thread": [], "pull": []}
    pushed: dict[str, list[float]] = {"thread": [], "pull": []}
    for rep in range(repeats):
        for d in ("thread", "pull") if rep % 2 == 0 else ("pull", "thread"):
            bucket = Bucket(800, robot.space, np.random.default_rng(seed))
            prod = real_producer(bucket, robot.name, net, d, seed)
            prod.start()
            try:
                if not bucket.wait_for(120.0, until=len, step_s=0.05):
                    raise RuntimeError(f"{d}: no batch within 120 s")
                bucket.wait_for(0.2)  # warm, as producer_overhead
                planner = RRTStar(checker, _PopThenUniform(bucket, robot.space, seed),
                                  RRTStarConfig(seed=seed, max_iterations=iterations, bidirectional=False))
                p0 = prod.produced
                r = planner.plan(start, goal, 600.0)
            finally:
                prod.stop()
            rates[d].append(r.iterations / r.search_time)
            pushed[d].append((prod.produced - p0) / r.search_time)
    pr = paired_ratio_verdict(rates["thread"], rates["pull"], bound=1.0, seed=seed)
    print(f"pull / thread paired ratio {pr['median']:.3f} [{pr['ci_low']:.3f}, {pr['ci_high']:.3f}] over "
          f"{pr['repeats']} repeats; it/s thread {np.median(rates['thread']):.0f}, pull {np.median(rates['pull']):.0f}; "
          f"pushed/s thread {np.median(pushed['thread']):.0f}, pull {np.median(pushed['pull']):.0f}", flush=True)
    return {"condition": "pull-vs-thread", "robot": robot.name, "scene": scene.name, "rates": rates,
            "pushed_per_s": pushed, "paired_pull_over_thread": pr, "iterations": iterations}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="jaco")
    ap.add_argument("--scene", default="cupboard")
    ap.add_argument("--conditions", nargs="+", default=["spin", "morph", "morph@1300", "process-thread", "process"],
                    help="spin | morph | morph@RATE | process | process-thread (the real producer, pull / drain thread)")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--compare-deliveries", action="store_true",
                    help="pair pull against thread delivery (ABBA) instead of each against no producer")
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    import torch
    from pdmp.bench.planners import command_line, machine_info, write_json
    from pdmp.inprocess import load_map_for, producer_overhead
    from pdmp.occupancy import map_to_bytes
    from pdmp.robots import load_robot
    from pdmp.scenes.builtin import builtin_scene

    torch.set_num_threads(1)
    robot = load_robot(args.robot)
    scene = builtin_scene(args.scene, robot.name)
    net, _ = load_map_for(scene)
    blob = map_to_bytes(net)
    rows = [compare_deliveries(robot, scene, net, args.repeats, args.iterations)] if args.compare_deliveries else []
    for cond in [] if args.compare_deliveries else args.conditions:
        kind, _, r = cond.partition("@")
        if kind not in ("spin", "morph", "process", "process-thread") or (r and kind != "morph"):
            ap.error(f"unknown condition {cond!r}")
        rate = float(r) if r else 0.0
        def factory(b, kind=kind, rate=rate):
            if kind.startswith("process"):
                return real_producer(b, robot.name, net, "thread" if kind == "process-thread" else "pull")
            return Neighbour(b, kind, robot.name, blob, rate)
        t0 = time.perf_counter()
        d = producer_overhead(robot, scene, net, iterations=args.iterations, producer="process",
                              repeats=args.repeats, producer_factory=factory)
        pr = d["paired"]
        d.update(condition=cond, robot=args.robot, scene=args.scene, wall_s=time.perf_counter() - t0)
        rows.append(d)
        print(f"{cond:12s} paired ratio {pr['median']:.3f} [{pr['ci_low']:.3f}, {pr['ci_high']:.3f}] "
              f"{pr['verdict']}; it/s without {d['median_without']:.0f}, with {d['median_with']:.0f}; "
              f"neighbour work/s {np.median(d['morphed_per_s_during_planning']):.0f}; cpu share "
              f"{d['cpu_share_median']['without']:.3f}/{d['cpu_share_median']['with']:.3f}", flush=True)
    out = {"benchmark": "overhead_interference", "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "machine": machine_info(), "command": command_line(), "argv": vars(args), "rows": rows}
    print(f"wrote {write_json(args.json, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
