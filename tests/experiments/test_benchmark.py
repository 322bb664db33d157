"""`jaxpush bench --quick` end to end: every section present, every figure finite and > 0.

Benchmarks are measured, not asserted (docs/design.md §9): this checks the schema of
bench.json and the invariants of its numbers (positivity, the ordering of percentiles, the
derived figures, the targets' verdicts against their figures), never a speed.
"""

import json
import math

import pytest

from jaxpush import bench, cli, hardware
from jaxpush import config as C
from jaxpush.bench import tick
from jaxpush.bench.targets import lookup

# several worker processes, each importing jax and compiling; one xdist worker takes the whole
# module (.ci/run's slow run uses --dist loadgroup), so the quick bench runs once, not per worker
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("bench")]

SIZES = bench.BenchSizes.quick()
SECTIONS = ["tick", "throughput", "fit", "memory", "scaling"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "out"
    cache = tmp_path_factory.mktemp("xla_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JAXPUSH_COMPILATION_CACHE", str(cache))
        mp.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
        assert cli.main(["bench", "--quick", "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "bench.json").read_text())
    # every compile the bench times is a real one: it neither read nor wrote the cache
    assert m["compilation_cache"] == "off" and not any(cache.rglob("*")), list(cache.rglob("*"))
    return out, m


def _finite_positive(x, where):
    assert isinstance(x, int | float) and not isinstance(x, bool), where
    assert math.isfinite(x) and x > 0, f"{where} = {x!r}"


def test_files_and_table(run):
    out, m = run
    assert sorted(p.name for p in out.iterdir()) == ["bench.json", "config.toml", "table.md"]
    text = (out / "table.md").read_text()
    assert text.startswith("# ") and text == bench.table(m)  # rendered from the JSON alone
    assert C.loads((out / "config.toml").read_text(), bench.BenchSizes) == SIZES
    assert m["quick"] is True and m["schema"] == bench.SCHEMA
    assert m["commit"] == "unknown" or len(m["commit"].split("+")[0]) == 40


def test_sections_machine_and_load(run):
    _, m = run
    assert m["sections"] == SECTIONS
    mc = m["machine"]
    assert mc["cpu_model"] and mc["jax"] and mc["devices"] and mc["backend"]
    assert isinstance(mc["vector_flags"], list)  # what a comparison across machines checks
    _finite_positive(mc["cores"], "machine.cores")
    _finite_positive(mc["memory_gib"], "machine.memory_gib")
    for where in [m, *(m[s] for s in SECTIONS)]:
        load = where["load_avg"]
        assert len(load["start"]) == 3 and len(load["end"]) == 3
        assert all(math.isfinite(x) and x >= 0 for x in load["start"] + load["end"])
    for s in SECTIONS:
        _finite_positive(m[s]["seconds"], f"{s}.seconds")
        g = m[s]["floor_us"]  # the gauge of the machine around the section
        assert g["calls"] == bench.machine.GAUGE_CALLS
        _finite_positive(g["start"], f"{s}.floor_us.start")
        _finite_positive(g["end"], f"{s}.floor_us.end")
    assert "| dispatch floor µs, start → end |" in bench.table(m)


def test_every_figure_is_finite_positive_and_ordered(run):
    _, m = run
    figs = bench.figures(m)
    for s in SECTIONS:
        assert any(p.startswith(s + ".") for p in figs), s
    for path, f in figs.items():
        st = bench.statistics(f)
        assert st, path
        for k, v in st.items():
            _finite_positive(v, f"{path}.{k}")
        if "p99" in st:  # a latency
            assert st["min"] <= st["p10"] <= st["median"] <= st["p90"] <= st["p99"] <= st["max"]
            assert f["n"] >= 1
        elif "median" in st:  # a rate over repeats
            assert st["min"] <= st["median"] <= st["max"], path
            assert f["repeats"] >= 1


def test_tick(run):
    _, m = run
    t = m["tick"]
    assert t["setup"]["async_dispatch"] is False
    for backend in ("exact", "exact_one_vector", "proxsuite"):
        assert t[backend]["n"] == SIZES.ticks and t[backend]["unit"] == "us"
        assert t["errors"][backend] == 0
    # the floor before the first pass and after each backend's pass of every round
    rounds = math.ceil(SIZES.ticks / tick.PASS_TICKS)
    assert t["dispatch_floor"]["n"] == tick.FLOOR_CALLS * (1 + 3 * rounds)
    floor_med = t["pass_medians_us"]["dispatch_floor"]
    assert len(floor_med) == 1 + 3 * rounds
    quiet = t["quiet"]
    assert quiet["factor"] == tick.QUIET_FACTOR
    mask = tick.quiet_passes(floor_med).reshape(rounds, 3)
    sizes = [min(tick.PASS_TICKS, SIZES.ticks - r * tick.PASS_TICKS) for r in range(rounds)]
    for j, backend in enumerate(("exact", "exact_one_vector", "proxsuite")):
        assert len(t["pass_medians_us"][backend]) == rounds
        assert quiet["passes"][backend] == {"quiet": int(mask[:, j].sum()), "total": rounds}
        n_quiet = sum(n for n, ok in zip(sizes, mask[:, j], strict=True) if ok)
        q = quiet[backend]
        assert (q is None) == (n_quiet == 0)
        if q is not None:
            assert q["n"] == n_quiet and q["min"] >= t[backend]["min"]
    fast = [f <= tick.QUIET_FACTOR * min(floor_med) for f in floor_med]
    assert quiet["passes"]["dispatch_floor"] == {"quiet": sum(fast), "total": len(floor_med)}
    assert quiet["dispatch_floor"]["n"] == tick.FLOOR_CALLS * sum(fast) >= tick.FLOOR_CALLS
    # the exact step's arguments, each part small enough for XLA's sequential execution
    parts = t["setup"]["part_sizes"]
    assert set(parts) == {"params", "carry", "input"}
    assert all(0 < n * 4 <= hardware.SEQUENTIAL_BUFFER_BYTES for v in parts.values() for n in v)
    assert "The exact step's arguments in parts of params " in bench.table(m)
    assert "| make_tick, exact QP, one vector per argument |" in bench.table(m)


def test_throughput(run):
    _, m = run
    th = m["throughput"]
    for hydro in ("lubricated", "rpb_effective"):
        for plant, batches, steps in (
            ("quasi_static", SIZES.batches, SIZES.steps),
            ("full", SIZES.full_batches, SIZES.full_steps),
        ):
            p = th[hydro][plant]
            assert [r["batch"] for r in p["batched"].values()] == list(batches)
            best = 0.0
            for r in p["batched"].values():
                assert r["steps"] == steps
                e, s = r["episode_steps_per_s"], r["substeps_per_s"]
                # sub-steps per second = episode-steps per second × sub-steps per period
                assert s["median"] == pytest.approx(e["median"] * p["substeps"], rel=1e-9)
                best = max(best, e["median"])
            loop = p["loop"]["episode_steps_per_s"]["median"]
            assert p["batched_over_loop"]["value"] == pytest.approx(best / loop, rel=1e-9)
            # the default plant's quasi-static loop again, compiled with XLA's defaults
            if (hydro, plant) == ("lubricated", "quasi_static"):
                (d,) = p["xla_defaults"].values()
                assert d["batch"] == max(b for b in batches if b <= 4096)
                assert d["steps"] == steps
            else:
                assert "xla_defaults" not in p
    table = bench.table(m)
    assert "| lubricated | quasi_static, XLA's default options |" in table


def test_fit_and_memory(run):
    _, m = run
    g = m["fit"]["setup"]
    assert g["fits"] == 2 * len(SIZES.fit_neurons) * SIZES.fit_seeds
    assert g["steps"] == SIZES.fit_steps and g["table1_grid"] is False
    # the CPU of the cold grid: at most every core busy for its whole wall time
    assert 0 < m["fit"]["cold_cpu"]["value"] <= (g["workers"] + 0.5) * m["fit"]["cold"]["value"]
    runs = m["memory"]["runs"]
    assert sorted(runs) == sorted(
        f"{r}_b{b}" for r in ("metrics", "full") for b in SIZES.memory_batches
    )
    for r in runs.values():
        assert r["steps"] == SIZES.memory_steps
        assert r["peak_rss"]["value"] >= r["baseline_rss"]["value"]
    for b in SIZES.memory_batches:
        # the full record holds every period's Step; the metrics are one row per episode
        assert runs[f"full_b{b}"]["result"]["value"] > 10 * runs[f"metrics_b{b}"]["result"]["value"]


def test_scaling(run):
    _, m = run
    runs = m["scaling"]["runs"]
    assert [r["devices"] for r in runs.values()] == list(SIZES.scaling_devices)
    for r in runs.values():
        assert r["batch"] == r["devices"] * SIZES.scaling_batch
    base = runs[str(SIZES.scaling_devices[0])]
    for way in ("program", "runner"):
        assert base[way]["speedup"]["value"] == pytest.approx(1.0)
        for r in runs.values():
            e, b = r[way]["episode_steps_per_s"], base[way]["episode_steps_per_s"]
            assert r[way]["speedup"]["value"] == pytest.approx(e["median"] / b["median"])


def test_targets_agree_with_their_figures(run):
    _, m = run
    assert set(m["targets"]) == {t.name for t in bench.TARGETS}
    for t in bench.TARGETS:
        v = m["targets"][t.name]
        assert isinstance(v["met"], bool) and isinstance(v["applies"], bool)
        assert v["goal"] == t.goal and v["sense"] == t.sense
        if v["figure"] is None:  # a section the run skipped (--quick: the main job)
            assert v["measured"] is None and not v["applies"] and not v["met"]
            continue
        assert v["measured"] == lookup(m, v["figure"])
        ok = v["measured"] <= v["goal"] if v["sense"] == "<=" else v["measured"] >= v["goal"]
        assert v["met"] == (v["applies"] and ok), t.name
        try:  # the floor is there exactly where the run recorded the CPU time of the work
            cpu = lookup(m, bench.targets.CPU_OF[t.name])
        except KeyError:  # not a wall-time target, or a section the run skipped
            assert v["cpu_floor"] is None, t.name
        else:
            assert v["cpu_floor"] == pytest.approx(cpu / m["machine"]["cores"]), t.name
    assert m["targets"]["fit_grid_cold_s"]["cpu_floor"] is not None  # --quick times the grid too
    # --quick measures no batch of 4096 and not the Table I grid: those goals do not apply
    for name in ("quasi_static_batched_steps_per_s", "batched_over_loop", "fit_grid_cold_s"):
        assert m["targets"][name]["applies"] is False and m["targets"][name]["met"] is False
    assert "main_job" not in m["sections"]  # --quick skips it
    for name in ("main_job_cold_s", "main_job_warm_s"):
        assert m["targets"][name]["figure"] is None


def test_compare_with_itself_gives_ratios_of_one(run, tmp_path, capsys):
    out, m = run
    f = str(out / "bench.json")
    assert cli.main(["bench", "--compare", f, f, "--out", str(tmp_path / "cmp")]) == 0
    printed = capsys.readouterr().out
    c = json.loads((tmp_path / "cmp" / "bench.json").read_text())
    ratios = c["compare"]["ratios"]
    n_headline = sum(
        len(set(bench.HEADLINE) & set(bench.statistics(fig))) for fig in bench.figures(m).values()
    )
    assert len(ratios) == n_headline > 0
    assert all(r["ratio"] == 1.0 for r in ratios.values())
    assert "Compared with" in printed and "| new / old |" in printed
    text = (tmp_path / "cmp" / "table.md").read_text()
    assert text == bench.table(c) and "Compared with" in text


def test_refusals(run, tmp_path, capsys):
    out, _ = run
    # a non-empty --out is refused before any work; so is a --compare file that is missing
    assert cli.main(["bench", "--quick", "--out", str(out)]) == cli.EXIT_BAD_INPUT
    missing = str(tmp_path / "nope.json")
    assert cli.main(["bench", "--compare", missing, missing]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "not empty" in err and "nope.json" in err
