"""The benchmark's pure parts on hand-made figures: statistics, figures, comparison, targets
and the sizes' config round trip, the report's CPU columns. Nothing is timed here (the run itself:
tests/experiments/test_benchmark.py)."""

import math

import pytest

from jaxpush import bench
from jaxpush import config as C
from jaxpush.bench import machine as M
from jaxpush.bench import report


def test_stats_rate_value():
    s = M.stats([3e-6, 1e-6, 2e-6, 4e-6], 1e6)
    assert s["unit"] == "us" and s["n"] == 4
    assert s["min"] == 1.0 and s["max"] == 4.0 and s["median"] == 2.5
    assert s["min"] <= s["p10"] <= s["median"] <= s["p90"] <= s["p99"] <= s["max"]
    r = M.rate(100, [2.0, 1.0, 4.0], "episode_steps/s")
    assert (r["min"], r["median"], r["max"], r["repeats"]) == (25.0, 50.0, 100.0, 3)
    assert M.value(2, "x") == {"unit": "x", "value": 2.0}


def _metrics(batches=(1, 4096), qs=(1e6, 6e6), fit_cold=5.0, tick=(40.0, 150.0)):
    rows = {
        str(b): {
            "batch": b,
            "steps": 10,
            "episode_steps_per_s": M.rate(b * 10 * 1.0, [b * 10 / v], "episode_steps/s"),
            "substeps_per_s": M.rate(b * 40 * 1.0, [b * 10 / v], "substeps/s"),
        }
        for b, v in zip(batches, qs, strict=True)
    }
    loop = M.rate(10, [10 / 1e4], "episode_steps/s")
    plant = {"substeps": 4, "batched": rows, "loop": {"episode_steps_per_s": loop}}
    plant["batched_over_loop"] = M.value(max(qs) / 1e4, "x")
    lat = {"unit": "us", "median": tick[0], "p10": 1.0, "p90": 1.0, "p99": tick[1]}
    return {
        "commit": "0" * 40,
        "quick": False,
        "tick": {"exact": {**lat, "min": 1.0, "max": 1.0, "n": 10}, "errors": {"exact": 0}},
        "throughput": {"lubricated": {"quasi_static": plant, "full": plant}},
        "fit": {"setup": {"table1_grid": True}, "cold": M.value(fit_cold, "s")},
    }


def test_figures_and_a_comparison_with_itself():
    m = _metrics()
    figs = bench.figures(m)
    assert "tick.exact" in figs and "fit.cold" in figs
    assert "throughput.lubricated.quasi_static.batched.4096.episode_steps_per_s" in figs
    assert all("unit" in f for f in figs.values())
    assert "n" not in bench.statistics(figs["tick.exact"])
    c = bench.compare_runs(m, m)
    assert c["against"]["commit"] == "0" * 40
    assert c["ratios"] and all(r["ratio"] == 1.0 for r in c["ratios"].values())
    assert "tick.exact.median" in c["ratios"] and "tick.exact.p99" in c["ratios"]
    assert "tick.exact.p10" not in c["ratios"]  # headline statistics only


def test_comparison_ratios_are_new_over_old_and_skip_what_one_run_lacks():
    old, new = _metrics(tick=(40.0, 150.0)), _metrics(tick=(20.0, 150.0))
    del new["fit"]
    new["tick"]["exact"]["p99"] = math.nan  # null in a JSON file: no ratio
    r = bench.compare_runs(new, old)["ratios"]
    assert r["tick.exact.median"]["ratio"] == 0.5
    assert "tick.exact.p99" not in r and not any(k.startswith("fit.") for k in r)
    assert "Compared with" in bench.compare_table(bench.compare_runs(new, old))


def test_a_comparison_names_what_differs_between_the_machines():
    old, new = _metrics(), _metrics()
    machine = {"cpu_model": "AMD EPYC", "vector_flags": ["avx", "avx2"], "cores": 2}
    old["machine"] = dict(machine)
    new["machine"] = machine | {"vector_flags": ["avx", "avx2", "avx512f"]}
    c = bench.compare_runs(new, old)
    assert "vector_flags" in c["machine_differs"] and "cpu_model" not in c["machine_differs"]
    assert "machines differ in" in bench.compare_table(c)
    same = bench.compare_runs(old, old)
    assert same["machine_differs"] == []
    assert "machines differ" not in bench.compare_table(same)
    del old["machine"]["vector_flags"]  # an older record cannot show the same CPU
    assert "vector_flags" in bench.compare_runs(new, old)["machine_differs"]


def test_targets_apply_only_to_what_was_measured():
    t = bench.evaluate(_metrics())
    assert set(t) == {x.name for x in bench.TARGETS}
    qs = t["quasi_static_batched_steps_per_s"]
    assert qs["figure"].endswith("batched.4096.episode_steps_per_s.median")
    assert qs["measured"] == pytest.approx(6e6) and qs["applies"] and qs["met"]
    assert t["tick_median_us"]["met"] and t["tick_p99_us"]["met"] and t["fit_grid_cold_s"]["met"]
    # no batch of 4096: the goal does not apply, and is not met, whatever the figure
    small = bench.evaluate(_metrics(batches=(1, 16), qs=(1e6, 9e6)))
    for name in ("quasi_static_batched_steps_per_s", "batched_over_loop"):
        assert not small[name]["applies"] and not small[name]["met"]
    slow = bench.evaluate(_metrics(fit_cold=9.0, tick=(60.0, 250.0)))
    assert not slow["fit_grid_cold_s"]["met"] and slow["fit_grid_cold_s"]["applies"]
    assert not slow["tick_median_us"]["met"] and not slow["tick_p99_us"]["met"]


def test_sizes_round_trip_through_their_config_file():
    for sizes in (bench.BenchSizes(), bench.BenchSizes.quick()):
        assert C.loads(C.dumps(sizes), bench.BenchSizes) == sizes
    with pytest.raises(ValueError, match="ticks"):
        bench.BenchSizes(ticks=-1)
    with pytest.raises(ValueError, match="batches"):
        bench.BenchSizes(batches=())
    assert bench.BenchSizes(scaling_devices=()).scaling_devices == ()  # no scaling section


def test_main_job_targets_apply_only_when_it_ran():
    t = bench.evaluate(_metrics())  # no main_job section (a --quick run skips it)
    for name in ("main_job_cold_s", "main_job_warm_s"):
        assert t[name]["measured"] is None and not t[name]["applies"] and not t[name]["met"]
    m = _metrics()
    run = {"wall": M.value(40.0, "s"), "in_process": M.value(35.0, "s")}
    m["main_job"] = {"skipped": False, "cold": run, "warm": {**run, "wall": M.value(12.0, "s")}}
    t = bench.evaluate(m)
    assert t["main_job_cold_s"]["measured"] == 40.0 and not t["main_job_cold_s"]["met"]
    assert t["main_job_warm_s"]["measured"] == 12.0 and t["main_job_warm_s"]["met"]
    assert bench.BenchSizes.quick().main_job == 0 and bench.BenchSizes().main_job == 1
    assert "main_job.warm.wall" in bench.figures(m)


def test_wall_time_targets_carry_the_cpu_floor_of_their_work():
    m = _metrics()
    m["machine"] = {"cores": 2}
    m["fit"]["cold_cpu"] = M.value(24.5, "s")

    def run(wall, cpu):
        return {
            "wall": M.value(wall, "s"),
            "in_process": M.value(wall - 3, "s"),
            "cpu": M.value(cpu, "s"),
        }

    m["main_job"] = {"skipped": False, "cold": run(42.7, 64.3), "warm": run(12.0, 14.9)}
    t = bench.evaluate(m)
    assert t["fit_grid_cold_s"]["cpu_floor"] == pytest.approx(12.25)
    assert t["main_job_cold_s"]["cpu_floor"] == pytest.approx(32.15)
    assert t["main_job_warm_s"]["cpu_floor"] == pytest.approx(7.45)
    # a floor above the goal: no overlap of the same work can meet it
    assert t["main_job_cold_s"]["cpu_floor"] > t["main_job_cold_s"]["goal"]
    for name in ("tick_median_us", "batched_over_loop", "full_batched_substeps_per_s"):
        assert t[name]["cpu_floor"] is None  # not the wall time of recorded CPU work
    text = report._targets(t)
    assert "CPU s / cores" in text and "| 32.1 |" in text and "| 12.2 |" in text
    # a run without CPU times (an earlier bench.json, a skipped main job): no floor
    del m["fit"]["cold_cpu"]
    m["main_job"] = {"skipped": True, "config": "configs/icra.toml"}
    t = bench.evaluate(m)
    assert all(v["cpu_floor"] is None for v in t.values())
    del m["machine"]
    assert bench.evaluate(m)["fit_grid_cold_s"]["cpu_floor"] is None
    old = {k: {f: x for f, x in v.items() if f != "cpu_floor"} for k, v in t.items()}
    assert "CPU s / cores" not in report._targets(old)


def test_cpu_seconds_render_with_the_cores_they_kept_busy():
    m = _metrics()
    m["fit"].update(compile=M.value(4.0, "s"), warm=M.value(2.0, "s"), cold_cpu=M.value(9.0, "s"))
    m["fit"]["setup"].update(activations=["a"], neurons=[8], seeds=1, fits=1, steps=1, rows=1)
    m["fit"]["setup"]["batch"] = "auto (cpu)"
    m["fit"]["adam_steps_per_s"] = M.value(1.0, "steps/s")
    runs = {
        k: {"wall": M.value(w, "s"), "in_process": M.value(w - 5, "s"), "cpu": M.value(c, "s")}
        for k, w, c in (("cold", 40.0, 74.0), ("warm", 12.0, 13.5))
    }
    m["main_job"] = {"skipped": False, "config": "configs/icra.toml", **runs, "cache_entries": 3}
    text = report._fit(m["fit"]) + report._main_job(m["main_job"])  # the two sections
    assert "| CPU of the cold run (cores busy) | 9 (1.80) |" in text
    assert "| run | command s | in-process s (`wall_time_s`) | CPU s (cores busy) |" in text
    assert "| cold (empty compilation cache) | 40 | 35 | 74 (1.85) |" in text
    assert "| warm (the cache it left) | 12 | 7 | 13.5 (1.12) |" in text
    assert M.cpu_seconds() > 0 and M.cpu_seconds(children=True) >= 0


def test_quiet_passes_are_those_between_two_fast_floor_passes():
    from jaxpush.bench.tick import QUIET_FACTOR, fast_passes, quiet_passes

    q = 9.0 * QUIET_FACTOR
    assert fast_passes([9.0, 16.0, q, q * 1.01]).tolist() == [True, False, True, False]
    assert quiet_passes([9.0, 9.2, 16.0, 9.1, q, q * 1.01]).tolist() == [
        True,
        False,  # a slow floor pass after it
        False,  # a slow floor pass before it
        True,  # at the factor: still quiet
        False,
    ]
    assert quiet_passes([20.0, 20.0]).tolist() == [True]  # relative to the run's fastest
    for bad in ([9.0], [9.0, math.nan], [9.0, 0.0], [[9.0, 9.0]]):
        with pytest.raises(ValueError, match="floor_medians_us"):
            quiet_passes(bad)


def _with_quiet(m: dict, quiet_passes: int, median: float, p99: float) -> dict:
    lat = {"unit": "us", "median": median, "p10": 1.0, "p90": 1.0, "p99": p99, "n": 1}
    m["tick"]["quiet"] = {
        "factor": 1.2,
        "passes": {"exact": {"quiet": quiet_passes, "total": 30}},
        "exact": {**lat, "min": 1.0, "max": 1.0} if quiet_passes else None,
    }
    return m


def test_tick_targets_read_the_quiet_passes_when_there_are_enough():
    # slow over all ticks, fast in the quiet passes: the goal reads the quiet ones
    t = bench.evaluate(_with_quiet(_metrics(tick=(60.0, 250.0)), 20, 38.0, 120.0))
    for name, v in (("tick_median_us", 38.0), ("tick_p99_us", 120.0)):
        assert t[name]["figure"].startswith("tick.quiet.exact.")
        assert t[name]["measured"] == v and t[name]["applies"] and t[name]["met"]
    # the other way round: fast over all ticks never meets a goal the quiet passes miss
    t = bench.evaluate(_with_quiet(_metrics(tick=(40.0, 150.0)), 20, 55.0, 210.0))
    assert not t["tick_median_us"]["met"] and not t["tick_p99_us"]["met"]
    # too few quiet passes: the run did not measure a quiet machine
    few = bench.MIN_QUIET_PASSES - 1
    t = bench.evaluate(_with_quiet(_metrics(), few, 38.0, 120.0))
    assert t["tick_median_us"]["measured"] == 38.0 and not t["tick_median_us"]["applies"]
    assert not t["tick_median_us"]["met"]
    t = bench.evaluate(_with_quiet(_metrics(), 0, 38.0, 120.0))
    assert t["tick_median_us"]["figure"] is None and t["tick_median_us"]["measured"] is None
    assert not t["tick_median_us"]["met"]


def test_the_tick_table_shows_the_quiet_passes_beside_all_ticks():
    lat = {"unit": "us", "median": 60.0, "p10": 36.0, "p90": 90.0, "p99": 170.0}
    lat |= {"min": 34.0, "max": 900.0, "n": 12000}
    t = {
        "setup": {"frames": 100, "hydro": "lubricated", "letter": "C", "async_dispatch": False},
        "compile_s": {"exact": M.value(1.0, "s"), "proxsuite": M.value(1.0, "s")},
        "errors": {"exact": 0, "proxsuite": 0},
        "exact": lat,
        "proxsuite": lat,
    }
    old = report._tick(t)  # a run from before the quiet passes
    assert "quiet" not in old and "| make_tick, exact QP | 60 | 36 | 90 | 170 | 34–900 |" in old
    t["setup"] |= {"pass_ticks": 400, "floor_calls": 100}
    t["quiet"] = {
        "factor": 1.2,
        "passes": {"exact": {"quiet": 22, "total": 30}, "proxsuite": {"quiet": 0, "total": 30}},
        "exact": lat | {"median": 38.0, "p99": 120.0},
        "proxsuite": None,
    }
    new = report._tick(t)
    assert "| make_tick, exact QP | 60 | 36 | 90 | 170 | 34–900 | 38 | 120 | 22/30 |" in new
    assert "| make_tick, proxsuite QP | 60 | 36 | 90 | 170 | 34–900 | – | – | 0/30 |" in new
    assert "within 1.2× of the fastest floor pass" in new


def test_a_section_records_the_gauge_of_the_machine_at_its_start_and_end():
    calls = []
    with M.Section(lambda: calls.append(1)) as s:
        pass
    rec = s.record()
    assert len(calls) == 2 * (M.GAUGE_CALLS + 1)  # one untimed call per reading
    g = rec["floor_us"]
    assert g["calls"] == M.GAUGE_CALLS and g["start"] > 0 and g["end"] > 0
    with M.Section() as s:
        pass
    assert "floor_us" not in s.record() and s.record()["seconds"] >= 0
    m = {"sections": ["tick", "fit"]}
    for name, (a, b) in (("tick", (9.0, 9.5)), ("fit", (9.5, 17.0))):
        m[name] = {"load_avg": {"start": [1.0], "end": [1.5]}, "seconds": 2.0}
        m[name]["floor_us"] = {"start": a, "end": b, "calls": 500}
    text = report._loads(m)
    assert "| fit | 1 → 1.5 | 9.5 → 17 | 2 |" in text and "median of 500 calls" in text
    del m["fit"]["floor_us"]  # a run from before the gauge: no column
    assert "dispatch floor" not in report._loads(m)


def test_throughput_repeats_go_round_by_round():
    from jaxpush.bench.throughput import interleaved

    order = []
    calls = {k: (lambda k=k: order.append(k)) for k in ("16", "4096", "loop")}
    ts = interleaved(calls, 3)
    assert order == ["16", "4096", "loop"] * 3
    assert {k: len(v) for k, v in ts.items()} == {"16": 3, "4096": 3, "loop": 3}
    assert all(t >= 0 for v in ts.values() for t in v)
