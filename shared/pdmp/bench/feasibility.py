"""``pdmp bench feasibility``: how many prior vs morphed samples are collision free, and at what coverage.

For one robot in one scene:

1. the scene's occupancy map is learned from simulated depth (or loaded: ``--map FILE``, or the
   cache of :mod:`pdmp.maps`);
2. ``N`` configurations are drawn from the uniform prior and the *same* ``N`` are morphed with
   :class:`pdmp.morph.Morpher` at its default :class:`~pdmp.morph.MorphConfig` (paired samples, so
   the comparison sees only the morph); both sets are checked with the exact
   :class:`~pdmp.collision.CollisionChecker`;
3. **coverage** (does the morph collapse onto a few basins?): ``M`` valid references are drawn
   uniformly (rejection sampling with the exact checker). ``r`` is the median distance from a
   reference to its nearest valid prior sample; a reference is covered by a set when a valid
   sample of that set lies within ``r``; ``coverage_ratio = covered(morphed) / covered(prior)``
   (about half of the references are covered by the prior, by construction of ``r``). Distances
   are the planning space's own metric (:meth:`pdmp.space.JointSpace.distance`): continuous joints
   are periodic, which :class:`scipy.spatial.cKDTree` handles exactly through ``boxsize``
   (bounded joints get a box three times their range, so they never wrap);
4. **throughput**: morphed configurations per second of ``Morpher.morph`` alone on the whole batch,
   on one CPU thread (``torch.set_num_threads(1)``) or the GPU, after a warm-up call.

Targets (paper: 1.4x to 3.2x fewer wasted samples): morphed infeasible fraction at most one third of
the prior's, with ``coverage_ratio >= 0.9``.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import asdict, is_dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial import cKDTree

from ..errors import MapError, PlanningError
from .planners import add_morph_arguments, morph_config_from_args

if TYPE_CHECKING:
    import torch

log = logging.getLogger(__name__)

HELP = "prior vs morphed sample feasibility, coverage, morph throughput and map quality"
INFEASIBLE_RATIO_MAX = 1.0 / 3.0
COVERAGE_RATIO_MIN = 0.9


def _periodic_embedding(space, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points in ``[0, L)`` and box sizes ``L`` so that cKDTree's toroidal metric equals
    ``space.distance``: ``(B, dof) -> (B, dof), (dof,)``."""
    cont = np.asarray(space.continuous, dtype=bool)
    lo, ext = np.asarray(space.lower, float), np.asarray(space.extent, float)
    L = np.where(cont, 2.0 * np.pi, 3.0 * ext)
    X = np.where(cont, np.mod(np.asarray(Q, float) + np.pi, 2.0 * np.pi), np.asarray(Q, float) - lo)
    X = np.clip(X, 0.0, np.nextafter(L, 0.0))
    return X, L


def nearest_distances(space, refs: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Distance ``(M,)`` from each reference ``(M, dof)`` to its nearest sample ``(S, dof)`` (inf if S = 0)."""
    if len(samples) == 0:
        return np.full(len(refs), np.inf)
    Xs, L = _periodic_embedding(space, samples)
    Xr, _ = _periodic_embedding(space, refs)
    d, _ = cKDTree(Xs, boxsize=L).query(Xr, k=1)
    return d


def coverage(space, refs: np.ndarray, prior_valid: np.ndarray, morphed_valid: np.ndarray) -> dict[str, Any]:
    """The coverage measure of the module docstring for valid sample sets of equal draw counts."""
    d_prior = nearest_distances(space, refs, prior_valid)
    d_morph = nearest_distances(space, refs, morphed_valid)
    r = float(np.median(d_prior))
    cov_p = int((d_prior <= r).sum())
    cov_m = int((d_morph <= r).sum())
    return {
        "references": len(refs),
        "radius": r,
        "covered_prior": cov_p,
        "covered_morphed": cov_m,
        "ratio": cov_m / cov_p if cov_p else float("nan"),
    }


def valid_references(checker, space, m: int, rng: np.random.Generator, max_draws: int | None = None) -> np.ndarray:
    """``m`` configurations uniform over the valid set (rejection sampling): ``(m, dof)``."""
    max_draws = max_draws or max(200 * m, 100_000)
    out, drawn = [], 0
    batch = max(2 * m, 512)
    while sum(len(o) for o in out) < m:
        if drawn >= max_draws:
            raise PlanningError(f"only {sum(len(o) for o in out)} valid configurations in {drawn} uniform draws "
                                f"(need {m} references): is the scene blocking the whole robot?")
        Q = space.sample_uniform(rng, batch)
        drawn += batch
        out.append(Q[checker.is_valid_batch(Q)])
    return np.concatenate(out)[:m]


def _to_numpy(Q) -> np.ndarray:
    import torch  # lazy: `pdmp --help` and `pdmp request` start without torch
    if isinstance(Q, torch.Tensor):
        return Q.detach().cpu().double().numpy()
    return np.asarray(Q, dtype=float)


def _timed_morph(morpher, Q: np.ndarray, device: torch.device) -> tuple[np.ndarray, float, float]:
    """Morph ``Q`` once (after a warm-up): ``(morphed, wall seconds, CPU seconds of this thread)``.
    The thread's CPU time is what one core spent, unaffected by other processes sharing the machine."""
    import torch  # lazy: `pdmp --help` and `pdmp request` start without torch
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _to_numpy(morpher.morph(Q[: min(len(Q), 256)]))  # warm-up (allocations, CUDA kernels)
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0, c0 = time.perf_counter(), time.thread_time()
        out = _to_numpy(morpher.morph(Q))  # to numpy: includes the device sync
        dt, ct = time.perf_counter() - t0, time.thread_time() - c0
    finally:
        torch.set_num_threads(prev)
    return out, dt, ct


def _map_quality_from_meta(meta: dict[str, Any]) -> dict[str, Any]:
    return {
        "accuracy": meta.get("accuracy"),
        "occupied_recall": meta.get("occupied_recall"),
        "free_accuracy": meta.get("free_accuracy"),
        "train_seconds": meta.get("seconds"),
        "n_points": meta.get("n_points"),
        "epochs": meta.get("epochs"),
        "hidden": meta.get("hidden"),
    }


def _evaluate_map(net, scene, seed: int) -> dict[str, Any]:
    """Accuracy of a loaded map on fresh simulated depth of the scene (when its file has no stats)."""
    from ..sensing import simulate_depth

    data = simulate_depth(scene, rng=np.random.default_rng(seed + 7))
    p = net.predict(data.xyz) > 0.5
    y = data.label.astype(bool)
    return {
        "accuracy": float((p == y).mean()),
        "occupied_recall": float((p & y).sum() / max(int(y.sum()), 1)),
        "free_accuracy": float((~p & ~y).sum() / max(int((~y).sum()), 1)),
        "train_seconds": None,
        "n_points": len(data),
    }


def run_feasibility(
    robot: Any = "panda",
    scene: Any = "divider",
    samples: int = 2000,
    device: str = "auto",
    map_path: str | None = None,
    references: int = 1000,
    seed: int = 0,
    morph_config: Any = None,
    occupancy_config: Any = None,
    cache: Any = True,
    progress: bool = False,
) -> dict[str, Any]:
    """Run the benchmark of the module docstring; returns the JSON-able result dict.

    ``robot``: a name or a :class:`~pdmp.robots.Robot`; ``scene``: a built-in name, a scene file path
    or a :class:`~pdmp.scenes.model.Scene`. ``map_path``: use this map file instead of learning one.
    ``cache``: the :func:`pdmp.maps.learn_or_load_map` cache (True, a directory, or False).
    """
    from ..collision import CollisionChecker
    from ..device import resolve_device
    from ..kinematics import TorchKinematics
    from ..maps import learn_or_load_map
    from ..morph import MorphConfig, Morpher
    from ..occupancy import load_map
    from ..robots import Robot, load_robot
    from ..scenes.model import Scene

    if samples < 10:
        raise PlanningError(f"feasibility bench: samples must be >= 10, got {samples}")
    rob = robot if isinstance(robot, Robot) else load_robot(str(robot))
    if isinstance(scene, Scene):
        sc = scene
    else:
        from ..scenes.builtin import get_scene

        sc = get_scene(str(scene), rob.name)
    dev = resolve_device(device)

    if map_path:
        net, meta = load_map(map_path)
        quality = _map_quality_from_meta(meta)
        if quality["accuracy"] is None:
            quality.update(_evaluate_map(net, sc, seed))
        quality.update(source=str(map_path), cached=None)
    else:
        net, meta = learn_or_load_map(sc, config=occupancy_config, cache=cache, progress=progress)
        quality = _map_quality_from_meta(meta)
        quality.update(source="simulated depth", cached=bool(meta.get("cached")))
    net = net.to(dev).eval()
    for p in net.parameters():
        p.requires_grad_(False)

    checker = CollisionChecker(rob, sc)
    kin = TorchKinematics(rob, device=dev)
    mcfg = morph_config or MorphConfig()
    morpher = Morpher(rob, net, kin, mcfg)

    rng = np.random.default_rng(seed)
    space = rob.space
    Q_prior = space.sample_uniform(rng, samples)
    Q_morph, dt, ct = _timed_morph(morpher, Q_prior, dev)
    if Q_morph.shape != Q_prior.shape:
        raise MapError(f"morph returned shape {Q_morph.shape} for a batch of shape {Q_prior.shape}")
    v_prior = checker.is_valid_batch(Q_prior)
    v_morph = checker.is_valid_batch(Q_morph)
    # The map knows the scene only: split off the self-collisions it cannot see.
    alone = CollisionChecker(rob, Scene(f"{sc.name}-empty", (), sc.workspace))
    s_prior = alone.is_valid_batch(Q_prior)
    s_morph = alone.is_valid_batch(Q_morph)
    e_prior = float((s_prior & ~v_prior).mean())
    e_morph = float((s_morph & ~v_morph).mean())
    refs = valid_references(checker, space, references, np.random.default_rng(seed + 1))
    cov = coverage(space, refs, Q_prior[v_prior], Q_morph[v_morph])

    f_prior, f_morph = float(v_prior.mean()), float(v_morph.mean())
    inf_ratio = (1.0 - f_morph) / (1.0 - f_prior) if f_prior < 1.0 else float("nan")
    result = {
        "robot": rob.name,
        "scene": sc.name,
        "device": str(dev),
        "seed": seed,
        "prior": {"samples": samples, "valid": int(v_prior.sum()), "feasible_fraction": f_prior,
                  "infeasible_fraction": 1.0 - f_prior, "self_collision_fraction": float(1.0 - s_prior.mean()),
                  "scene_collision_fraction": e_prior},
        "morphed": {"samples": samples, "valid": int(v_morph.sum()), "feasible_fraction": f_morph,
                    "infeasible_fraction": 1.0 - f_morph, "self_collision_fraction": float(1.0 - s_morph.mean()),
                    "scene_collision_fraction": e_morph,
                    "mean_displacement": float(np.mean(space.distance(Q_prior, Q_morph)))},
        "infeasible_ratio": inf_ratio,
        # scene collisions only (self-collision free but hitting the scene): what the map can fix
        "scene_infeasible_ratio": e_morph / e_prior if e_prior > 0 else float("nan"),
        "coverage_ratio": cov["ratio"],
        "coverage": cov,
        "throughput_per_s": samples / dt if dt > 0 else float("inf"),
        "throughput": {"seconds": dt, "batch": samples, "threads": 1 if dev.type == "cpu" else None,
                       "thread_cpu_seconds": ct,
                       "per_s_thread_cpu": samples / ct if ct > 0 else float("inf")},
        "morph": {"steps": int(getattr(morpher, "steps", mcfg.steps)), "body_points": int(kin.n_points),
                  "self_collision_spheres": (int(morpher.self_collision.n_spheres)
                                             if getattr(morpher, "self_collision", None) is not None else 0)},
        "map": quality,
        "morph_config": asdict(mcfg) if is_dataclass(mcfg) else str(mcfg),
        "targets": {
            "infeasible_ratio_max": INFEASIBLE_RATIO_MAX,
            "coverage_ratio_min": COVERAGE_RATIO_MIN,
            "met": bool(inf_ratio <= INFEASIBLE_RATIO_MAX and cov["ratio"] >= COVERAGE_RATIO_MIN),
        },
    }
    return result


def format_summary(r: dict[str, Any]) -> str:
    """A readable multi-line summary of a :func:`run_feasibility` result."""
    m = r["map"]

    def f(x, fmt=".4f"):
        return "n/a" if x is None else format(x, fmt)

    lines = [
        f"feasibility: robot {r['robot']}, scene {r['scene']}, device {r['device']}",
        f"  map      accuracy {f(m.get('accuracy'))}  occupied recall {f(m.get('occupied_recall'))}  "
        f"train {f(m.get('train_seconds'), '.1f')} s  ({m.get('source')}{', cached' if m.get('cached') else ''})",
        f"  prior    {r['prior']['valid']:>7d} / {r['prior']['samples']} valid  "
        f"feasible {r['prior']['feasible_fraction']:.3f}",
        f"  morphed  {r['morphed']['valid']:>7d} / {r['morphed']['samples']} valid  "
        f"feasible {r['morphed']['feasible_fraction']:.3f}",
        f"  infeasible ratio morphed/prior {r['infeasible_ratio']:.3f} (target <= {INFEASIBLE_RATIO_MAX:.3f}); "
        f"scene collisions only {r['scene_infeasible_ratio']:.3f}",
        f"  self-collision fraction prior {r['prior']['self_collision_fraction']:.3f}, "
        f"morphed {r['morphed']['self_collision_fraction']:.3f} (the map does not model the robot)",
        f"  coverage ratio {r['coverage_ratio']:.3f} (target >= {COVERAGE_RATIO_MIN}; "
        f"{r['coverage']['references']} refs, r = {r['coverage']['radius']:.3f})",
        f"  throughput {r['throughput_per_s']:,.0f} morphed configs/s (wall), "
        f"{r['throughput'].get('per_s_thread_cpu', float('nan')):,.0f} per thread-CPU second",
        f"  targets met: {'yes' if r['targets']['met'] else 'no'}",
    ]
    return "\n".join(lines)


# ------------------------------------------------------------------------------- CLI glue (argparse)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``pdmp bench feasibility``."""
    p.add_argument("--robot", default="panda", help="panda, ur5 or jaco (default panda)")
    p.add_argument("--scene", default="divider", help="built-in scene name or scene file (default divider)")
    p.add_argument("--samples", type=int, default=2000, help="prior samples = morphed samples (default 2000)")
    p.add_argument("--references", type=int, default=1000, help="valid references for coverage (default 1000)")
    p.add_argument("--device", default="auto", help="auto (CUDA if available), cpu or cuda")
    p.add_argument("--map", dest="map_path", default=None, help="use this map file instead of learning one")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-cache", action="store_true", help="learn the map afresh, do not read/write the cache")
    add_morph_arguments(p)


def run_from_args(args: argparse.Namespace) -> dict[str, Any]:
    mcfg = morph_config_from_args(args)
    return run_feasibility(
        robot=args.robot, scene=args.scene, samples=args.samples, device=args.device, map_path=args.map_path,
        references=args.references, seed=args.seed, morph_config=mcfg, cache=not args.no_cache, progress=True,
    )
