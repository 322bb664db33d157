"""``table.md`` of a benchmark run: Markdown tables rendered from ``bench.json`` alone.

The title is the one heading (``# ``); sections are bold paragraphs, so the table keeps its
shape inside a README block (``jaxpush.commands.reproduce.block_text``).

:func:`table` is a pure function of the metrics as written (so a committed ``table.md`` can
be checked against its ``bench.json``); :func:`compare_table` renders the ratios of
:func:`jaxpush.bench.compare.compare_runs`, which :func:`table` appends when the metrics carry a
``"compare"`` entry.
"""

from jaxpush.report import fmt, markdown_table

__all__ = ["compare_table", "table"]

UNITS = {"us": "µs", "x": "×"}


def _unit(u: str) -> str:
    return UNITS.get(u, u)


def _range(f: dict) -> str:
    return f"{fmt(f['min'])}–{fmt(f['max'])}"


def _load(s: dict) -> str:
    return f"{fmt(s['load_avg']['start'][0])} → {fmt(s['load_avg']['end'][0])}"


def _machine(m: dict) -> str:
    mc = m["machine"]
    return (
        f"Machine: {mc['cpu_model']}"
        + (f" ({' '.join(mc['vector_flags'])})" if mc.get("vector_flags") else "")
        + f", {mc['cores']} cores, {fmt(mc['memory_gib'])} GiB, "
        f"Python {mc['python']}, jax {mc['jax']} ({mc['backend']}, "
        f"{len(mc['devices'])} device(s)). Load average (1 min) {fmt(m['load_avg']['start'][0])}"
        f" at the start, {fmt(m['load_avg']['end'][0])} at the end; {fmt(m['seconds'])} s in all"
        + (" (`--quick`: smoke sizes, not the reported figures)" if m["quick"] else "")
        + f". Commit `{m.get('commit', 'unknown')}`."
        + (
            " Persistent compilation cache off: every compile timed here is a real one.\n"
            if m.get("compilation_cache") == "off"
            else " The persistent compilation cache may have served compiles (older run).\n"
        )
    )


def _tick(t: dict) -> str:
    quiet = t.get("quiet")  # absent in runs before the floor gauged the machine per pass
    rows = []
    for key, label in (
        ("exact", "make_tick, exact QP"),
        ("exact_one_vector", "make_tick, exact QP, one vector per argument"),
        ("proxsuite", "make_tick, proxsuite QP"),
        ("dispatch_floor", "trivial executable (dispatch floor)"),
    ):
        if key not in t:  # runs before the one-vector comparison
            continue
        f = t[key]
        row = [label] + [fmt(f[k]) for k in ("median", "p10", "p90", "p99")] + [_range(f)]
        if quiet is not None:
            q, p = quiet[key], quiet["passes"][key]
            row += [fmt(q["median"]), fmt(q["p99"])] if q else ["–", "–"]
            row.append(f"{p['quiet']}/{p['total']}")
        rows.append(row)
    s = t["setup"]
    sizes = s.get("part_sizes")  # absent in runs before the tick's arguments came in parts
    one_vector = (
        ' ("one vector per argument": the same step without parts, timed in the same rotation)'
        if "exact_one_vector" in t
        else ""
    )
    parts = (
        " The exact step's arguments in parts of "
        + "; ".join(f"{k} {'+'.join(str(n) for n in v)}" for k, v in sizes.items())
        + f" elements{one_vector}."
        if sizes
        else ""
    )
    head = ["tick", "median µs", "p10 µs", "p90 µs", "p99 µs", "min–max µs"]
    passes = ""
    if quiet is not None:
        head += ["quiet: median µs", "quiet: p99 µs", "quiet passes"]
        passes = (
            f" Timed in passes of {s['pass_ticks']} ticks, the backends in turn, with"
            f" {s['floor_calls']} floor calls before and after each; *quiet*: the passes whose"
            f" floor passes on both sides were within {fmt(quiet['factor'])}× of the fastest"
            " floor pass (the floor's own row: its quiet passes), so a phase in which the"
            " machine ran slower is seen and set apart."
        )
    return (
        "**Controller tick (NumPy → NumPy)**\n\n"
        + markdown_table(head, rows)
        + f"\n{t['exact']['n']} ticks per backend over {s['frames']} frames of a closed loop "
        f"(quasi-static {s['hydro']} plant, letter {s['letter']}), asynchronous dispatch "
        f"{'on' if s['async_dispatch'] else 'off'}; compile {fmt(t['compile_s']['exact']['value'])}"
        f" s (exact), {fmt(t['compile_s']['proxsuite']['value'])} s (proxsuite); errors "
        f"{t['errors']['exact']} / {t['errors']['proxsuite']}.{parts}{passes}\n"
    )


def _throughput(th: dict) -> str:
    rows = []
    for hydro in ("lubricated", "rpb_effective"):
        for plant in ("quasi_static", "full"):
            p = th[hydro][plant]
            for r in p["batched"].values():
                e, s = r["episode_steps_per_s"], r["substeps_per_s"]
                rows.append(
                    [hydro, plant, str(r["batch"]), str(r["steps"]), fmt(e["median"]), _range(e)]
                    + [fmt(s["median"]), fmt(r["first_call_s"]["value"])]
                )
            for r in p.get("xla_defaults", {}).values():
                e, s = r["episode_steps_per_s"], r["substeps_per_s"]
                rows.append(
                    [hydro, f"{plant}, XLA's default options", str(r["batch"]), str(r["steps"])]
                    + [fmt(e["median"]), _range(e), fmt(s["median"])]
                    + [fmt(r["first_call_s"]["value"])]
                )
            lp = p["loop"]
            e = lp["episode_steps_per_s"]
            rows.append(
                [hydro, f"{plant}, Python loop", "1", str(lp["steps"]), fmt(e["median"]), _range(e)]
                + [fmt(lp["substeps_per_s"]["median"]), "–"]
            )
    ratios = ", ".join(
        f"{hydro} {plant} {fmt(th[hydro][plant]['batched_over_loop']['value'])}×"
        for hydro in ("lubricated", "rpb_effective")
        for plant in ("quasi_static", "full")
    )
    head = ["hydro", "plant", "batch", "steps", "episode-steps/s", "min–max", "sub-steps/s"]
    return (
        "**Closed-loop throughput**\n\n"
        + markdown_table(head + ["first call s"], rows)
        + f"\nMedian of {th['setup']['repeats']} timed calls after the first (which compiles); "
        f'metrics only; "XLA\'s default options": the same program compiled without '
        "`jaxpush.compiling`'s options. Best batched over the Python loop: "
        f"{ratios}.\n"
    )


def _cpu(cpu: dict, wall: dict) -> str:
    """CPU seconds and, in brackets, the cores they kept busy over ``wall``."""
    c, w = cpu["value"], wall["value"]
    return f"{fmt(c)} ({c / w:.2f})" if w > 0 else fmt(c)


def _fit(f: dict) -> str:
    s = f["setup"]
    rows = [
        ["cold (compile included)", fmt(f["cold"]["value"])],
        ["of which compile events", fmt(f["compile"]["value"])],
        ["warm (the same grid again)", fmt(f["warm"]["value"])],
    ]
    if "cold_cpu" in f:  # a bench.json from before CPU time was recorded has none
        rows.insert(2, ["CPU of the cold run (cores busy)", _cpu(f["cold_cpu"], f["cold"])])
    return (
        "**Fitting: the Table I grid**\n\n"
        + markdown_table(["grid", "seconds"], rows)
        + f"\n{len(s['activations'])} activations × neurons {s['neurons']} × {s['seeds']} seeds = "
        f"{s['fits']} fits of {s['steps']} Adam steps on {s['rows']} rows per seed "
        f"(one `fit_many` call, batch {s['batch']}"
        + (f", {s['workers']} fits at a time" if "workers" in s else "")
        + f"); warm {fmt(f['adam_steps_per_s']['value'])} "
        f"Adam steps/s.\n"
    )


def _memory(m: dict) -> str:
    rows = [
        [r["record"], str(r["batch"]), str(r["steps"])]
        + [fmt(r[k]["value"], 4) for k in ("peak_rss", "baseline_rss")]
        + [fmt(r["result"]["value"])]
        for r in m["runs"].values()
    ]
    head = ["record", "batch", "steps", "peak RSS MiB", "before the batch MiB", "result MiB"]
    return (
        "**Peak memory of a tracking batch**\n\n"
        + markdown_table(head, rows)
        + "\nOne fresh process per row (quasi-static lubricated plant); "
        "`resource.getrusage` peak resident set.\n"
    )


def _scaling(sc: dict) -> str:
    rows = []
    for r in sc["runs"].values():
        cells = [str(r["devices"]), str(r["batch"]), str(r["steps"])]
        for way in ("program", "runner"):
            e = r[way]["episode_steps_per_s"]
            cells += [fmt(e["median"]), _range(e), fmt(r[way]["speedup"]["value"])]
        rows.append(cells)
    head = ["host devices", "batch", "steps"]
    head += ["program episode-steps/s", "min–max", "speed-up"]
    head += ["Runner.run episode-steps/s", "min–max", "speed-up"]
    return (
        "**Scaling over forced host devices**\n\n"
        + markdown_table(head, rows)
        + "\nprogram: the vmapped episodes under `shard_map`, inputs on the devices; "
        "Runner.run: whole `jaxpush.sweep.Runner.run` calls (host-side stacking included). "
        "Forced host devices share the machine's cores.\n"
    )


def _main_job(j: dict) -> str:
    if j["skipped"]:
        return f"**The main job**\n\nSkipped (no `{j['config']}`).\n"
    runs = (("cold (empty compilation cache)", "cold"), ("warm (the cache it left)", "warm"))
    cpu = all("cpu" in j[k] for _, k in runs)  # not in a bench.json from before it was recorded
    rows = [
        [label, fmt(j[k]["wall"]["value"]), fmt(j[k]["in_process"]["value"])]
        + ([_cpu(j[k]["cpu"], j[k]["wall"])] if cpu else [])
        for label, k in runs
    ]
    head = ["run", "command s", "in-process s (`wall_time_s`)"]
    return (
        f"**The main job: `jaxpush run {j['config']}`**\n\n"
        + markdown_table(head + (["CPU s (cores busy)"] if cpu else []), rows)
        + f"\nEach run a fresh interpreter; the cold run left {j['cache_entries']} "
        + (
            f"compiled and {j['stored_programs']} traced programs (`jaxpush.program_cache`).\n"
            if "stored_programs" in j
            else "cache entries.\n"  # a bench.json from before the program store
        )
    )


def _targets(targets: dict) -> str:
    floors = any("cpu_floor" in t for t in targets.values())  # absent in earlier runs
    rows = [
        [
            name,
            t["what"],
            f"{t['sense']} {fmt(t['goal'])} {_unit(t['unit'])}",
            fmt(t["measured"]),
        ]
        + ([fmt(t.get("cpu_floor"))] if floors else [])
        + ["yes" if t["applies"] else "no", "yes" if t["met"] else "no"]
        for name, t in targets.items()
    ]
    head = ["target", "figure", "goal", "measured"] + (["CPU s / cores"] if floors else [])
    return (
        "**Targets**\n\n"
        + markdown_table(head + ["applies", "met"], rows)
        + "\n`applies`: the run measured the sizes the goal is about (not in `--quick`)."
        + (
            " `CPU s / cores`: the run's CPU seconds for that work over the machine's cores, "
            "the least wall time the same work can take here however it overlaps; a goal "
            "below it needs less work, not better overlap.\n"
            if floors
            else "\n"
        )
    )


def _loads(m: dict) -> str:
    gauged = all("floor_us" in m[s] for s in m["sections"])  # absent in earlier runs
    rows = []
    for s in m["sections"]:
        row = [s, _load(m[s])]
        if gauged:
            g = m[s]["floor_us"]
            row.append(f"{fmt(g['start'])} → {fmt(g['end'])}")
        rows.append(row + [fmt(m[s]["seconds"])])
    head = ["section", "load average (1 min), start → end"]
    head += ["dispatch floor µs, start → end"] if gauged else []
    note = (
        f"\nThe dispatch floor: the median of {m[m['sections'][0]]['floor_us']['calls']} calls"
        " of a trivial compiled executable in the benchmark's own process, the gauge of the"
        " machine's speed (docs/benchmark.md).\n"
        if gauged
        else ""
    )
    return "**Load per section**\n\n" + markdown_table(head + ["seconds"], rows) + note


def compare_table(comparison: dict) -> str:
    """The ratios new/old of :func:`jaxpush.bench.compare.compare_runs` as a Markdown table."""
    a = comparison["against"]
    rows = [
        [path, _unit(r["unit"]), fmt(r["old"]), fmt(r["new"]), fmt(r["ratio"])]
        for path, r in comparison["ratios"].items()
    ]
    differs = comparison.get("machine_differs") or []
    warn = (
        f"The two runs' machines differ in {', '.join(differs)}: these ratios measure the"
        " machine as well as the code.\n\n"
        if differs
        else ""
    )
    return (
        f"**Compared with commit `{a['commit']}`**\n\n"
        + warn
        + markdown_table(["figure", "unit", "old", "new", "new / old"], rows)
        + "\nFor µs and s lower is better; for rates and × higher is better.\n"
    )


_SECTIONS = {
    "tick": _tick,
    "throughput": _throughput,
    "fit": _fit,
    "memory": _memory,
    "scaling": _scaling,
    "main_job": _main_job,
}


def table(metrics: dict) -> str:
    """The whole report (first line a ``# `` title) from the metrics of ``bench.json``."""
    parts = [
        f"# Performance (`jaxpush bench{' --quick' if metrics['quick'] else ''}`)\n",
        _machine(metrics),
    ]
    parts += [_SECTIONS[s](metrics[s]) for s in metrics["sections"]]
    parts += [_targets(metrics["targets"]), _loads(metrics)]
    if "compare" in metrics:
        parts.append(compare_table(metrics["compare"]))
    return "\n".join(parts)
