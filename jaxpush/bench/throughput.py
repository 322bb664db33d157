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

Figures: rates (median, min, max over the repeats), first-call seconds, the ratio.
"""

import jax

import jaxpush.bench.machine as M
import jaxpush.bench.rig as R

__all__ = ["HYDROS", "PLANTS", "run"]

HYDROS = ("lubricated", "rpb_effective")
PLANTS = ("quasi_static", "full")


def _periods(shared) -> int:
    return int(shared.track.refs.x_des.shape[0])


def _batched(plant, shared, batches, repeats: int, xla_defaults: bool = False) -> dict:
    f = R.batch_program(plant, xla_defaults=xla_defaults)
    steps = _periods(shared)
    rows = {}
    for B in batches:
        x_a0, keys = R.batch_inputs(shared, B)

        def call(x_a0=x_a0, keys=keys):
            jax.block_until_ready(f(shared, x_a0, keys))

        first = M.timed(call)
        ts = [M.timed(call) for _ in range(repeats)]
        rows[str(B)] = {
            "batch": B,
            "steps": steps,
            "episode_steps_per_s": M.rate(B * steps, ts, "episode_steps/s"),
            "substeps_per_s": M.rate(B * steps * plant.substeps, ts, "substeps/s"),
            "first_call_s": M.value(first, "s"),
        }
    return rows


def _loop(plant, shared, repeats: int) -> dict:
    steps = _periods(shared)
    step, carry0, refs = R.step_program(plant, shared)
    keys = R.loop_keys(steps)

    def passes():
        c = carry0
        for i in range(steps):
            c = step(c, refs[i], keys[i])
        jax.block_until_ready(c)

    c = carry0
    for i in range(min(steps, 5)):  # compile, then the C++ fast path
        c = step(c, refs[i], keys[i])
    jax.block_until_ready(c)
    ts = [M.timed(passes) for _ in range(repeats)]
    return {
        "steps": steps,
        "episode_steps_per_s": M.rate(steps, ts, "episode_steps/s"),
        "substeps_per_s": M.rate(steps * plant.substeps, ts, "substeps/s"),
    }


def _plant(plant, rig, full: bool, batches, steps, loop_steps, repeats, xla_defaults=False):
    params = rig.full_tables if full else rig.tables
    shared = R.shared_episode(rig, steps, params)
    batched = _batched(plant, shared, batches, repeats)
    loop = _loop(plant, R.shared_episode(rig, loop_steps, params), repeats)
    best = max(r["episode_steps_per_s"]["median"] for r in batched.values())
    out = {
        "substeps": plant.substeps,
        "batched": batched,
        "loop": loop,
        "batched_over_loop": M.value(best / loop["episode_steps_per_s"]["median"], "x"),
    }
    if xla_defaults:
        B = max([b for b in batches if b <= 4096] or [min(batches)])
        out["xla_defaults"] = _batched(plant, shared, [B], repeats, xla_defaults=True)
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
