"""Section ``throughput``: batched closed-loop episodes against the same step in a Python loop.

For each hydrodynamic model (``lubricated``, the default, and ``rpb_effective``) and each
plant (quasi-static, full), in this process:

  batched   :func:`jaxpush.bench.rig.batch_program` (``jaxpush.episode.run`` vmapped over
            lanes with their own start and noise, metrics only) at every batch size: the
            first call (compile included) and ``repeats`` timed calls after it, as
            episode-steps/s (one step = one control period) and plant sub-steps/s
            (× ``plant.substeps``);
  loop      :func:`jaxpush.bench.rig.step_program`: one control period per jitted call,
            state kept on the device, called in a Python loop (what a user without vmap
            would do), ``repeats`` passes of ``loop_steps`` periods after a warm-up;
  batched_over_loop   the best batched episode-steps/s over the loop's;
  xla_defaults  (lubricated quasi-static) the batched program at the largest batch up to
            4096 compiled with XLA's default options instead of ``jaxpush.compiling``'s,
            beside it in the same process.

Every program of a plant is compiled (its first call) before any is timed; the timed
repeats then go round by round (:func:`interleaved`: each batch size, XLA's defaults and a
loop pass once per round), so the ratios compare calls made in the same minutes. Timed one
after the other instead, the batched-over-loop ratio of one commit read 115×, 82× and 76×
in three runs while the host's speed changed between the two measurements.

Figures: rates (median, min, max over the repeats), first-call seconds, the ratio.
"""

import functools
from collections.abc import Callable

import jax

import jaxpush.bench.machine as M
import jaxpush.bench.rig as R

__all__ = ["HYDROS", "PLANTS", "interleaved", "run"]

HYDROS = ("lubricated", "rpb_effective")
PLANTS = ("quasi_static", "full")


def _periods(shared) -> int:
    return int(shared.track.refs.x_des.shape[0])


def _batch_call(f, shared, x_a0, keys) -> None:
    jax.block_until_ready(f(shared, x_a0, keys))


def _loop_call(step, carry0, refs, keys, steps: int) -> None:
    c = carry0
    for i in range(steps):
        c = step(c, refs[i], keys[i])
    jax.block_until_ready(c)


def _batched_row(B: int, steps: int, substeps: int, first: float, ts) -> dict:
    return {
        "batch": B,
        "steps": steps,
        "episode_steps_per_s": M.rate(B * steps, ts, "episode_steps/s"),
        "substeps_per_s": M.rate(B * steps * substeps, ts, "substeps/s"),
        "first_call_s": M.value(first, "s"),
    }


def interleaved(calls: dict[str, Callable[[], object]], repeats: int) -> dict[str, list[float]]:
    """Seconds of ``repeats`` calls of each of ``calls``, round by round (each round calls
    every one once), so that a machine that changes speed during the section shifts them
    alike and their ratios hold."""
    ts: dict[str, list[float]] = {k: [] for k in calls}
    for _ in range(repeats):
        for k, call in calls.items():
            ts[k].append(M.timed(call))
    return ts


def _plant(plant, rig, full: bool, batches, steps, loop_steps, repeats, xla_defaults=False):
    params = rig.full_tables if full else rig.tables
    shared = R.shared_episode(rig, steps, params)
    periods = _periods(shared)
    f = R.batch_program(plant)
    calls, first = {}, {}
    for B in batches:
        x_a0, keys = R.batch_inputs(shared, B)
        calls[str(B)] = functools.partial(_batch_call, f, shared, x_a0, keys)
        first[str(B)] = M.timed(calls[str(B)])  # compiles
    if xla_defaults:
        B_def = max([b for b in batches if b <= 4096] or [min(batches)])
        f_def = R.batch_program(plant, xla_defaults=True)
        calls["xla_defaults"] = functools.partial(
            _batch_call, f_def, shared, *R.batch_inputs(shared, B_def)
        )
        first["xla_defaults"] = M.timed(calls["xla_defaults"])
    loop_shared = R.shared_episode(rig, loop_steps, params)
    loop_periods = _periods(loop_shared)
    step, carry0, refs = R.step_program(plant, loop_shared)
    keys = R.loop_keys(loop_periods)
    _loop_call(step, carry0, refs, keys, min(loop_periods, 5))  # compile, then the C++ fast path
    calls["loop"] = functools.partial(_loop_call, step, carry0, refs, keys, loop_periods)

    ts = interleaved(calls, repeats)
    subs = plant.substeps
    batched = {str(B): _batched_row(B, periods, subs, first[str(B)], ts[str(B)]) for B in batches}
    loop = {
        "steps": loop_periods,
        "episode_steps_per_s": M.rate(loop_periods, ts["loop"], "episode_steps/s"),
        "substeps_per_s": M.rate(loop_periods * subs, ts["loop"], "substeps/s"),
    }
    best = max(r["episode_steps_per_s"]["median"] for r in batched.values())
    out = {
        "substeps": subs,
        "batched": batched,
        "loop": loop,
        "batched_over_loop": M.value(best / loop["episode_steps_per_s"]["median"], "x"),
    }
    if xla_defaults:
        row = _batched_row(B_def, periods, subs, first["xla_defaults"], ts["xla_defaults"])
        out["xla_defaults"] = {str(B_def): row}
    return out


def run(sizes, on_part=None) -> dict:
    """The section; ``on_part(label)`` is called before each hydro model and plant."""
    out: dict = {
        "setup": {
            "steps": sizes.steps,
            "full_steps": sizes.full_steps,
            "repeats": sizes.repeats,
            "loop_steps": sizes.loop_steps,
            "full_loop_steps": sizes.full_loop_steps,
            "neurons": R.NEURONS,
            "record": "metrics",
        }
    }
    for hydro in HYDROS:
        if on_part:
            on_part(f"{hydro} set-up")
        rig = R.make_rig(hydro)
        out[hydro] = {"standoff_um": rig.standoff_um}
        if on_part:
            on_part(f"{hydro} quasi-static")
        out[hydro]["quasi_static"] = _plant(
            rig.plant,
            rig,
            False,
            sizes.batches,
            sizes.steps,
            sizes.loop_steps,
            sizes.repeats,
            xla_defaults=hydro == "lubricated",
        )
        if on_part:
            on_part(f"{hydro} full")
        out[hydro]["full"] = _plant(
            rig.full_plant,
            rig,
            True,
            sizes.full_batches,
            sizes.full_steps,
            sizes.full_loop_steps,
            sizes.repeats,
        )
    return out
