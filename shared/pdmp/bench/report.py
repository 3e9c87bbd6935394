"""Tables, PNG plots (matplotlib, Agg backend) and Markdown reports of the planner and MBM benchmarks.

- :func:`table1` / :func:`table2`: the paper's Table 1 (samples drawn and feasible shares, PDMP split
  into from-prior / from-morphed) and Table 2 (time to solution, success %) as header + rows;
- :func:`markdown_table`: rows as a GitHub Markdown table;
- :func:`success_curve`: the success rate against planning time ``S(t) = #{runs: tts <= t} / runs``
  (unsolved runs never count) on a time grid, the paper's "success-rate" figure; :func:`plot_success_rate`
  draws it per scene and variant;
- :func:`mean_cumulative_counts`: the mean over runs of the cumulative morphed and prior sample
  counts on a time grid (each run's step trace held at its last value after the run ended), the
  paper's "pct-of-morphed" figure; :func:`plot_sample_counts` draws it;
- :func:`write_planners_report` / :func:`mbm_markdown` / :func:`write_mbm_report`: the Markdown reports.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

PNG_DPI = 80  # small files: the report's PNGs stay well under a megabyte


def _f(x, spec: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def _pm(mean, std, spec: str = ".2f") -> str:
    if mean is None or not math.isfinite(mean):
        return "-"
    return f"{format(mean, spec)} ± {_f(std, spec)}"


def markdown_table(headers: list[str], rows: list[list[str]]) -> str:
    """A GitHub-flavoured Markdown table (first column left-aligned, the rest right-aligned)."""
    if any(len(r) != len(headers) for r in rows):
        raise ValueError("markdown_table: every row needs one cell per header")
    align = [":--"] + ["--:"] * (len(headers) - 1)
    out = ["| " + " | ".join(headers) + " |", "| " + " | ".join(align) + " |"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def table1(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Paper Table 1: per (scene, variant) the mean ± std over runs of samples drawn and feasible
    share, and for PDMP the from-prior / from-morphed counts and their feasible shares."""
    headers = ["scene", "variant", "samples", "feasible", "prior samples", "prior feasible",
               "morphed samples", "morphed feasible"]
    rows = []
    for e in result["results"]:
        if e["sampler"] == "none":
            continue  # STOMP draws no samples
        s, ss = e["samples"], e["samples_std"]
        f, fs = e["feasible_fraction"], e["feasible_fraction_std"]
        pd = e["sampler"] == "pdmp"
        rows.append([
            e["scene"], e["label"], _pm(s["total"], ss["total"], ".0f"), _pm(f["total"], fs["total"]),
            _pm(s["prior"], ss["prior"], ".0f") if pd else "-", _pm(f["prior"], fs["prior"]) if pd else "-",
            _pm(s["morphed"], ss["morphed"], ".0f") if pd else "-",
            _pm(f["morphed"], fs["morphed"]) if pd else "-",
        ])
    return headers, rows


def table2(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Paper Table 2: time to solution (mean ± std and median over solved runs, s) and success %."""
    headers = ["scene", "variant", "time to solution (s)", "median (s)", "success", "runs"]
    rows = []
    for e in result["results"]:
        t = e["time_to_solution"]
        rows.append([e["scene"], e["label"], _pm(t["mean"], t["std"], ".3f"), _f(t["median"], ".3f"),
                     f"{100 * e['success_rate']:.0f}%", str(e["runs"])])
    return headers, rows


def success_curve(tts: list[float], grid: np.ndarray) -> np.ndarray:
    """``S(t)`` on ``grid (T,)``: share of runs with a finite time to solution ``<= t``; ``(T,)``."""
    t = np.asarray([x if x is not None and math.isfinite(x) else np.inf for x in tts], dtype=float)
    if len(t) == 0:
        return np.zeros(len(grid))
    return (t[None, :] <= np.asarray(grid)[:, None]).mean(axis=1)


def mean_cumulative_counts(traces: list[list[list[float]]], grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over runs of the cumulative (morphed, prior) counts on ``grid (T,)``: two ``(T,)`` arrays.

    Each trace is ``[[t, morphed, prior], ...]`` ascending in ``t``; before its first point a run
    counts 0, after its last it holds the last value (the run had ended).
    """
    grid = np.asarray(grid, dtype=float)
    m = np.zeros(len(grid))
    p = np.zeros(len(grid))
    n = 0
    for tr in traces:
        if not tr:
            continue
        a = np.asarray(tr, dtype=float)
        i = np.searchsorted(a[:, 0], grid, side="right") - 1
        ok = i >= 0
        m[ok] += a[i[ok], 1]
        p[ok] += a[i[ok], 2]
        n += 1
    if n:
        m /= n
        p /= n
    return m, p


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _style(sampler: str) -> dict[str, Any]:
    return {"pdmp": {"ls": "-"}, "uniform": {"ls": "--"}}.get(sampler, {"ls": ":"})


def plot_success_rate(result: dict[str, Any], path: str | Path) -> Path:
    """Success rate against planning time per variant, one panel per scene (paper's "success-rate")."""
    plt = _plt()
    scenes = result["scenes"]
    budget = float(result["budget_s"])
    grid = np.linspace(0.0, budget, 400)
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.2 * len(scenes), 3.4), squeeze=False, sharey=True)
    planners = list(dict.fromkeys(e["planner"] for e in result["results"]))
    colors = {p: f"C{i}" for i, p in enumerate(planners)}
    for ax, scene in zip(axes[0], scenes, strict=True):
        for e in (e for e in result["results"] if e["scene"] == scene):
            s = success_curve([r["time_to_solution"] for r in e["per_run"]], grid)
            ax.plot(grid, 100 * s, color=colors[e["planner"]], label=e["label"], lw=1.5, **_style(e["sampler"]))
        ax.set_title(f"{result['robot']} / {scene}")
        ax.set_xlabel("planning time (s)")
        ax.set_xlim(0, budget)
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate (%)")
    _legend_below(fig, axes[0][0])
    fig.suptitle(f"success rate vs time ({result['runs']} runs per variant; solid PDMP, dashed uniform)", fontsize=9)
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    path = Path(path)
    fig.savefig(path, dpi=PNG_DPI)
    plt.close(fig)
    return path


def plot_sample_counts(result: dict[str, Any], path: str | Path) -> Path:
    """Mean cumulative morphed (solid) and prior (dashed) samples drawn against time by the PDMP
    planners, one panel per scene (paper's "pct-of-morphed"); the title gives the morphed share."""
    plt = _plt()
    scenes = result["scenes"]
    pd = [e for e in result["results"] if e["sampler"] == "pdmp"]
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.2 * len(scenes), 3.4), squeeze=False)
    planners = list(dict.fromkeys(e["planner"] for e in result["results"]))
    colors = {p: f"C{i}" for i, p in enumerate(planners)}
    for ax, scene in zip(axes[0], scenes, strict=True):
        entries = [e for e in pd if e["scene"] == scene]
        t_end = max([tr[-1][0] for e in entries for r in e["per_run"] for tr in [r["trace"]] if tr] or [1.0])
        grid = np.linspace(0.0, t_end, 300)
        for e in entries:
            m, p = mean_cumulative_counts([r["trace"] for r in e["per_run"]], grid)
            c = colors[e["planner"]]
            tot = m[-1] + p[-1]
            share = f"{100 * m[-1] / tot:.0f}%" if tot else "-"
            ax.plot(grid, m, color=c, ls="-", lw=1.5, label=f"{e['label']} morphed ({share})")
            ax.plot(grid, p, color=c, ls="--", lw=1.2, label=f"{e['label']} prior")
        ax.set_title(f"{result['robot']} / {scene}", fontsize=9)
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="upper left")
    axes[0][0].set_ylabel("cumulative samples (mean over runs)")
    fig.suptitle("samples drawn by the PDMP planners: morphed (solid, morphed share at the end) and prior (dashed)",
                 fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=PNG_DPI)
    plt.close(fig)
    return path


def _legend_below(fig, ax) -> None:
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(5, max(1, len(labels))), fontsize=7, frameon=False)


def _defensive_line(d) -> str:
    """The defensive mixture (:mod:`pdmp.mixture`) in words; results written before it existed had none."""
    if not d:
        return "no defensive mixture (the paper's sampler)"
    if not d.get("max_share"):
        return "defensive mixture off (the paper's sampler)"
    return (f"defensive mixture: the prior's share grows from {d['start_s']:g} s over {d['ramp_s']:g} s "
            f"to {d['max_share']:g}")


def _machine_line(m: dict[str, Any]) -> str:
    return (f"{m.get('cores')} CPU cores ({m.get('cpu_model')}), {m.get('memory_gb', '?')} GB RAM, "
            f"torch {m.get('torch')} on {m.get('torch_device')}, GPU: {m.get('gpu')}; "
            f"load average at start {m.get('load_average_at_start')}")


def planners_markdown(result: dict[str, Any], success_png: str = "success_rate.png",
                      counts_png: str = "pct_morphed.png") -> str:
    """The Markdown report of a :func:`pdmp.bench.planners.run_planners` result."""
    h1, r1 = table1(result)
    h2, r2 = table2(result)
    mc = result.get("morph_config", {})
    lines = [
        f"# PDMP planner benchmark: {result['robot']} on {', '.join(result['scenes'])}",
        "",
        f"Command: `{result['command']}`",
        "",
        f"Machine: {_machine_line(result['machine'])}.",
        "",
        f"{result['runs']} runs per variant, budget {result['budget_s']:g} s, seeds {result['seed']}.."
        f"{result['seed'] + result['runs'] - 1}, transport {result['transport']} ({result['producer']} producer, "
        f"bucket {result['bucket_capacity']}, batch {result['batch_size']}, warm-up {result['warmup_s']:g} s); "
        f"morph steps {mc.get('steps')}, eta {mc.get('eta')}, epsilon {mc.get('epsilon')}, cost {mc.get('cost')}; "
        f"{_defensive_line(result.get('defensive'))}. Wall time {result['wall_seconds'] / 60:.1f} min.",
        "",
        "Maps: " + "; ".join(f"{k} accuracy {_f(v.get('accuracy'), '.3f')}, occupied recall "
                             f"{_f(v.get('occupied_recall'), '.3f')}, train {_f(v.get('train_seconds'), '.0f')} s"
                             f"{' (cached)' if v.get('cached') else ''}" for k, v in result["maps"].items()),
        "",
        "## Table 1: samples drawn per run (mean ± std) and their feasible share",
        "",
        markdown_table(h1, r1),
        "",
        "## Table 2: time to first solution over solved runs (mean ± std, median) and success within the budget",
        "",
        markdown_table(h2, r2),
        "",
        "## Success rate against planning time",
        "",
        f"![success rate]({success_png})",
        "",
        "## Cumulative morphed and prior samples drawn by the PDMP planners",
        "",
        f"![pct of morphed]({counts_png})",
        "",
        "## Targets (issue 6)",
        "",
    ]
    for c in result.get("targets", {}).get("checks", []):
        nums = ", ".join(f"{k} {_f(v, '.3f')}" for k, v in c.items() if k in ("pdmp", "uniform", "ratio", "median"))
        lines.append(f"- {c['scene']} / {c['planner']}: `{c['check']}` ({nums}): **{'met' if c['met'] else 'missed'}**")
    return "\n".join(lines) + "\n"


def write_planners_report(result: dict[str, Any], directory: str | Path) -> Path:
    """Write ``report.md``, ``success_rate.png`` and ``pct_morphed.png`` into ``directory``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    plot_success_rate(result, d / "success_rate.png")
    plot_sample_counts(result, d / "pct_morphed.png")
    path = d / "report.md"
    path.write_text(planners_markdown(result))
    log.info("wrote %s", path)
    return path


def _morphed_share(s: dict[str, Any]) -> str:
    n = s.get("samples", {})
    tot = n.get("morphed", 0) + n.get("prior", 0)
    return f"{n['morphed'] / tot:.2f}" if tot else "-"


def mbm_table(results: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """One row per (run, set) of :func:`pdmp.bench.mbm.run_mbm` results."""
    headers = ["set", "planner", "sampler", "problems", "valid", "solved", "success", "median tts (s)",
               "p95 tts (s)", "median map (s)", "maps cached", "median map train (s)", "median producer start (s)",
               "morphed share", "median path length"]
    rows = []
    for r in results:
        for s in r["sets"]:
            t = s["time_to_solution"]
            rows.append([s["set"], r["planner"], r["sampler"], str(s["problems"]), str(s["valid"]), str(s["solved"]),
                         f"{100 * s['success_rate']:.1f}%" if s["valid"] else "-", _f(t["median"], ".3f"),
                         _f(t["p95"], ".3f"), _f(s["map_seconds"]["median"], ".1f"), str(s.get("map_cached", 0)),
                         _f(s.get("map_train_seconds", {}).get("median"), ".1f"),
                         _f(s.get("producer_start_seconds", {}).get("median"), ".1f"), _morphed_share(s),
                         _f(s["path_length"]["median"], ".2f")])
    return headers, rows


def mbm_markdown(results: list[dict[str, Any]]) -> str:
    """Markdown for one or more MBM results (e.g. the PDMP and the uniform run)."""
    h, rows = mbm_table(results)
    lines = ["# MotionBenchMaker (Panda)", ""]
    for r in results:
        lines.append(f"- `{r['command']}` ({r['budget_s']:g} s budget, limit {r.get('limit')})")
    if results:
        lines += ["", f"Machine: {_machine_line(results[0]['machine'])}."]
    lines += ["", markdown_table(h, rows), ""]
    return "\n".join(lines)


def write_mbm_report(results: list[dict[str, Any]], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(mbm_markdown(results))
    return path
