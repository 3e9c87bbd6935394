"""Aggregation, targets, tables, curves and the written report of ``pdmp.bench`` (planners, mbm, report)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pdmp.bench import mbm, report
from pdmp.bench.planners import (
    aggregate,
    downsample_trace,
    evaluate_targets,
    format_summary,
    run_record,
    stats,
)
from pdmp.types import PlanResult, PlanStatus


def _rec(seed, solved, tts, morphed=0, prior=10, mv=0, pv=5, trace=None):
    return {"seed": seed, "status": "solved" if solved else "timeout", "solved": solved,
            "time_to_solution": tts if solved else float("nan"), "planning_time": tts if solved else 1.0,
            "cost": 1.0 if solved else float("nan"), "iterations": 1, "checks": 1, "morphed": morphed,
            "prior": prior, "morphed_valid": mv, "prior_valid": pv,
            "trace": trace if trace is not None else [[0.0, 0, 0], [0.5, morphed, prior]], "bucket": None,
            "message": ""}


def _result():
    """Two scenes x rrtc (uniform, pdmp) with known numbers; pdmp twice as fast on 'a' only."""
    res = []
    for scene, fast in (("a", 0.5), ("b", 1.0)):
        u = [_rec(i, True, 2.0 + i) for i in range(2)] + [_rec(2, False, 0)]
        p = [_rec(i, True, fast * (2.0 + 0.5 * i) - 0.01, morphed=30, prior=10, mv=27, pv=5) for i in range(3)]
        res.append(aggregate(scene, "rrtc", "uniform", u, 10.0))
        res.append(aggregate(scene, "rrtc", "pdmp", p, 10.0))
    res.append(aggregate("a", "stomp", "none", [_rec(0, False, 0, prior=0, pv=0, trace=[])], 10.0))
    out = {"robot": "jaco", "scenes": ["a", "b"], "planners": ["rrtc", "stomp"], "runs": 3, "budget_s": 10.0,
           "seed": 0, "transport": "inproc", "producer": "thread", "warmup_s": 0.0, "bucket_capacity": 4096,
           "batch_size": 400, "morph_config": {"steps": 3, "eta": 0.05, "epsilon": 0.1, "cost": "logit"},
           "maps": {"a": {"accuracy": 0.98, "occupied_recall": 1.0, "train_seconds": 30.0, "cached": True}},
           "machine": {"cores": 2, "cpu_model": "x", "torch": "2", "torch_device": "cpu", "gpu": "no GPU"},
           "command": "pdmp bench planners --runs 3", "wall_seconds": 60.0, "results": res}
    out["targets"] = evaluate_targets(out)
    return out


def test_stats_ignore_nan_and_none():
    s = stats([1.0, float("nan"), 3.0, None], ("mean", "std", "median", "p95"))
    assert s["mean"] == 2.0 and s["std"] == 1.0 and s["median"] == 2.0
    assert s["p95"] == pytest.approx(2.9)
    assert all(math.isnan(v) for v in stats([float("nan")]).values())


def test_aggregate_counts_and_fractions():
    e = _result()["results"][1]  # scene a, pdmp
    assert e["label"] == "PDMP-RRT-Connect" and e["runs"] == 3 and e["successes"] == 3
    assert e["samples"] == {"total": 40.0, "morphed": 30.0, "prior": 10.0}
    assert e["feasible_fraction"]["total"] == pytest.approx(32 / 40)
    assert e["feasible_fraction"]["morphed"] == pytest.approx(0.9)
    assert e["feasible_fraction"]["prior"] == pytest.approx(0.5)
    assert e["morphed_share"]["mean"] == pytest.approx(0.75) and e["morphed_share"]["median"] == pytest.approx(0.75)
    assert e["samples_defensive"] == 0  # no bucket stats in these records
    u = _result()["results"][0]
    assert u["success_rate"] == pytest.approx(2 / 3)
    assert u["time_to_solution"]["mean"] == pytest.approx(2.5)  # unsolved runs are left out
    assert math.isnan(u["feasible_fraction"]["morphed"])  # uniform draws no morphed samples


def test_aggregate_reads_the_mixture_draws_from_the_bucket_stats():
    runs = [dict(_rec(i, True, 1.0, morphed=30, prior=10), bucket={"prior_defensive": d}) for i, d in enumerate((0, 6))]
    assert aggregate("a", "rrtc", "pdmp", runs, 10.0)["samples_defensive"] == pytest.approx(3.0)


def test_starved_pdmp_runs_are_counted_and_flagged_in_the_summary():
    """A run that planned >= 1 s with nothing pushed into its bucket (a dead or hung producer) is counted;
    a quick run solved before the first batch is not; the summary warns, as it does for a stalled feed."""
    runs = [dict(_rec(0, False, 0), bucket={"pushed": 0}),  # 1 s of planning, nothing pushed: starved
            dict(_rec(1, True, 0.05), bucket={"pushed": 0}),  # solved before any batch: fine
            dict(_rec(2, True, 3.0), bucket={"pushed": 800})]
    e = aggregate("a", "rrtc", "pdmp", runs, 10.0)
    assert e["starved_runs"] == 1
    assert aggregate("a", "rrtc", "uniform", [_rec(0, False, 0)], 10.0)["starved_runs"] == 0  # no bucket
    r = _result()
    assert "WARNING" not in format_summary(r)
    r["results"].append(e)
    r["feed"] = {"samplers": [{"scene": "a", "stalls": 2, "stall_after_s": 5.0}, {"scene": "b", "stalls": 0}]}
    text = format_summary(r)
    assert "WARNING a/PDMP-RRT-Connect: 1 run(s)" in text
    assert "the sampler for a stalled 2 time(s): asked to run, it sent nothing for 5 s" in text
    assert "sampler for b" not in text


def test_write_json_makes_folders_and_writes_nan_as_null(tmp_path):
    import json

    from pdmp.bench.planners import write_json

    path = write_json(tmp_path / "a" / "b.json", {"x": float("nan"), "y": [1.0, float("inf")], "z": {"w": 2}})
    assert path == tmp_path / "a" / "b.json"
    assert json.loads(path.read_text()) == {"x": None, "y": [1.0, None], "z": {"w": 2}}


def test_targets_name_what_failed():
    t = _result()["targets"]
    by = {(c["scene"], c["check"]): c for c in t["checks"]}
    ratio_a = by[("a", "mean_tts_pdmp / mean_tts_uniform <= 0.5")]
    ratio_b = by[("b", "mean_tts_pdmp / mean_tts_uniform <= 0.5")]
    assert ratio_a["met"] and ratio_a["ratio"] < 0.5
    assert not ratio_b["met"] and ratio_b["ratio"] > 0.9
    assert all(c["met"] for c in t["checks"] if c["check"].startswith("success"))
    assert not by[("b", "median_tts_pdmp < 1 s")]["met"]
    assert not t["met"]
    assert not any(c["planner"] == "stomp" for c in t["checks"])


def test_run_record_from_plan_result():
    r = PlanResult(status=PlanStatus.TIMEOUT, path=np.zeros((0, 6)), time_to_solution=float("nan"),
                   planning_time=1.0, samples_morphed=3, samples_prior=4, samples_morphed_valid=2,
                   samples_prior_valid=1, sample_trace=[(0.1 * i, i, i) for i in range(1000)])
    rec = run_record(r, 7)
    assert rec["seed"] == 7 and not rec["solved"] and math.isnan(rec["time_to_solution"])
    assert (rec["morphed"], rec["prior"], rec["morphed_valid"], rec["prior_valid"]) == (3, 4, 2, 1)
    assert len(rec["trace"]) <= 200 and rec["trace"][0][0] == 0.0 and rec["trace"][-1][1] == 999


def test_downsample_trace_keeps_short_traces():
    tr = [(0.0, 0, 0), (1.0, 2, 3)]
    assert downsample_trace(tr) == [[0.0, 0, 0], [1.0, 2, 3]]


def test_success_curve_is_a_cdf_of_solved_runs():
    grid = np.array([0.0, 1.0, 2.0, 5.0])
    s = report.success_curve([0.5, 1.5, float("nan"), None], grid)
    np.testing.assert_allclose(s, [0.0, 0.25, 0.5, 0.5])
    assert np.all(np.diff(s) >= 0)


def test_mean_cumulative_counts_hold_last_value():
    grid = np.array([0.0, 0.5, 1.0, 3.0])
    tr1 = [[0.0, 0, 0], [1.0, 10, 2]]
    tr2 = [[0.2, 4, 4], [2.0, 20, 6]]
    m, p = report.mean_cumulative_counts([tr1, tr2, []], grid)
    np.testing.assert_allclose(m, [0.0, 2.0, 7.0, 15.0])  # tr2 counts 0 before its first point
    np.testing.assert_allclose(p, [0.0, 2.0, 3.0, 4.0])


def test_tables_and_markdown():
    r = _result()
    h1, r1 = report.table1(r)
    assert len(r1) == 4 and all(len(row) == len(h1) for row in r1)  # STOMP draws no samples: no row
    pd_row = next(row for row in r1 if row[0] == "a" and row[1] == "PDMP-RRT-Connect")
    assert pd_row[4].startswith("10 ") and pd_row[6].startswith("30 ") and pd_row[7].startswith("0.90")
    h2, r2 = report.table2(r)
    assert len(r2) == 5 and r2[0][4] == "67%"
    md = report.markdown_table(h2, r2)
    assert md.count("\n") == len(r2) + 1 and md.startswith("| scene |")
    with pytest.raises(ValueError):
        report.markdown_table(["a", "b"], [["1"]])


def test_write_planners_report(tmp_path):
    path = report.write_planners_report(_result(), tmp_path / "rep")
    text = path.read_text()
    assert "Table 1" in text and "Table 2" in text and "pdmp bench planners --runs 3" in text
    assert "no GPU" in text and "**missed**" in text
    assert "no defensive mixture" in text  # these results carry none
    for png in ("success_rate.png", "pct_morphed.png"):
        data = (tmp_path / "rep" / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 2_000 < len(data) < 500_000


def test_mbm_summary_and_targets():
    recs = [{"problem": "s/1", "valid": False},
            {"problem": "s/2", "valid": True, "solved": True, "time_to_solution": 1.0, "path_length": 2.0,
             "map_seconds": 10.0, "map_cached": True, "map_train_seconds": 30.0},
            {"problem": "s/3", "valid": True, "solved": False, "time_to_solution": float("nan"),
             "path_length": float("nan"), "map_seconds": 12.0},
            {"problem": "s/4", "valid": True, "solved": True, "time_to_solution": 3.0, "path_length": 4.0,
             "map_seconds": 14.0}]
    s = mbm.summarize_set("s", recs)
    assert (s["problems"], s["valid"], s["solved"]) == (4, 3, 2)
    assert s["success_rate"] == pytest.approx(2 / 3)
    assert s["time_to_solution"]["median"] == 2.0 and s["time_to_solution"]["p95"] == pytest.approx(2.9)
    assert s["map_seconds"]["median"] == 12.0 and s["path_length"]["median"] == 3.0
    assert s["map_cached"] == 1 and s["map_train_seconds"]["median"] == 30.0
    res = {"sets": [s], "planner": "rrtc", "sampler": "pdmp", "budget_s": 10.0, "limit": 4,
           "command": "pdmp bench mbm", "machine": {"gpu": "no GPU"}}
    t = mbm.evaluate_targets(res)
    assert not t["met"] and t["checks"][0]["success_rate"] == pytest.approx(2 / 3)
    uni = {"sets": [dict(s, time_to_solution={"median": 1.5, "p95": 2.0})]}
    cmp = mbm.compare_medians(res, uni)
    assert cmp == [{"set": "s", "pdmp_median": 2.0, "uniform_median": 1.5, "met": False}]
    md = report.mbm_markdown([res])
    assert "| s | rrtc | pdmp | 4 | 3 | 2 | 66.7% |" in md
