"""The problem sizes of one benchmark run (``jaxpush bench``; ``--quick`` shrinks them)."""

import dataclasses

__all__ = ["BenchSizes"]


@dataclasses.dataclass(frozen=True)
class BenchSizes:
    """Sizes of every section; ``config.toml`` of a run records them (``config.dumps``).

    Episode lengths are control periods of 0.1 s (the 10 fps camera); 0 steps means the
    whole letter "I" (60 µm at 0.4 µm/s plus a 10 s hold: 1600+ periods).
    """

    # tick: ticks timed per backend, fed by the frames of one closed-loop run of "C"
    ticks: int = 12000
    tick_frames: int = 0  # frames of that run (0: the whole letter)
    # throughput: batched episodes, median of ``repeats`` timed calls after the first
    batches: tuple[int, ...] = (1, 16, 256, 4096, 16384)  # quasi-static plant
    steps: int = 100
    full_batches: tuple[int, ...] = (1, 16, 256, 4096)  # full plant
    full_steps: int = 10
    repeats: int = 5
    loop_steps: int = 2000  # quasi-static single episode-step in a Python loop
    full_loop_steps: int = 200  # full plant, likewise
    # fit: the Table I grid (2 activations × neurons × seeds), FitConfig defaults
    fit_neurons: tuple[int, ...] = (8, 16, 32, 64)
    fit_seeds: int = 8
    fit_rows: int = 800
    fit_steps: int = 0  # 0: FitConfig().steps
    # memory: one fresh process per (record, batch), records "full" and "metrics"
    memory_batches: tuple[int, ...] = (512, 2048)
    memory_steps: int = 0
    # scaling: throughput over forced host devices, a fixed batch per device
    scaling_devices: tuple[int, ...] = (1, 2, 4)
    scaling_batch: int = 4096
    scaling_steps: int = 50
    # main_job: 1 runs `jaxpush run configs/icra.toml` twice (cold, then warm cache); 0 skips
    main_job: int = 1

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            for x in v if isinstance(v, tuple) else (v,):
                if not (isinstance(x, int) and x >= 0):
                    raise ValueError(f"BenchSizes.{f.name}: expected ints >= 0, got {v!r}")
        for name in ("batches", "full_batches", "fit_neurons"):  # scaling_devices may be ()
            v = getattr(self, name)
            if not v or 0 in v:
                raise ValueError(f"BenchSizes.{name}: expected sizes >= 1, got {v!r}")
        for name in ("ticks", "repeats", "loop_steps", "full_loop_steps", "fit_seeds", "fit_rows"):
            v = getattr(self, name)
            if v < 1:
                raise ValueError(f"BenchSizes.{name}: expected >= 1, got {v!r}")

    @staticmethod
    def quick() -> "BenchSizes":
        """Tiny sizes: every section runs and every figure is produced (a smoke run; its
        time is mostly the compilation of each program)."""
        return BenchSizes(
            ticks=300,
            tick_frames=200,
            batches=(16,),
            steps=20,
            full_batches=(2,),
            full_steps=2,
            repeats=2,
            loop_steps=50,
            full_loop_steps=5,
            fit_neurons=(8,),
            fit_seeds=2,
            fit_rows=200,
            fit_steps=20,
            memory_batches=(8,),
            memory_steps=40,
            scaling_devices=(1, 2),
            scaling_batch=16,
            scaling_steps=10,
            main_job=0,  # minutes of compilation, not a smoke test
        )
