"""The CLI's persistent compilation cache: where it lives, how to turn it off, and that a
command really fills it (a second run then loads its programs instead of compiling), the
traced programs of jaxpush.program_cache included."""

import os
import subprocess
import sys

import pytest

from jaxpush import cli, program_cache


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    for k in ("JAX_COMPILATION_CACHE_DIR", "JAXPUSH_COMPILATION_CACHE", "XDG_CACHE_HOME"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cli.compilation_cache_dir() == str(tmp_path / ".cache" / "jaxpush" / "xla")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cli.compilation_cache_dir() == str(tmp_path / "xdg" / "jaxpush" / "xla")
    monkeypatch.setenv("JAXPUSH_COMPILATION_CACHE", str(tmp_path / "mine"))
    assert cli.compilation_cache_dir() == str(tmp_path / "mine")
    for off in ("off", "0", "OFF", "no"):
        monkeypatch.setenv("JAXPUSH_COMPILATION_CACHE", off)
        assert cli.compilation_cache_dir() is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))
    assert cli.compilation_cache_dir() == str(tmp_path / "jax")  # the user's own wins


@pytest.mark.slow  # a subprocess that imports jax and compiles the exploration program
def test_a_command_fills_the_cache(tmp_path):
    cache = tmp_path / "cache"
    env = dict(os.environ, JAXPUSH_COMPILATION_CACHE=str(cache))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    argv = [sys.executable, "-m", "jaxpush.cli", "collect", "--out", str(tmp_path / "d.csv")]
    argv += ["--set", "plant.kind=quasi_static", "--set", "collect.n_tracks=1"]
    argv += ["--set", "collect.track_duration_s=10"]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert cache.is_dir() and any(cache.iterdir()), "no program was cached"
    # the exploration program and the plant's tables, traced once, kept for the next run
    assert len(list((cache / program_cache.STORE_SUBFOLDER).glob("*.program"))) == 2
    again = subprocess.run(argv + ["--force"], env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert len(list((cache / program_cache.STORE_SUBFOLDER).glob("*.program"))) == 2


def test_every_program_is_cached_however_quick(monkeypatch, tmp_path):
    import jax

    monkeypatch.setenv("JAXPUSH_COMPILATION_CACHE", str(tmp_path / "c"))
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    before = (
        jax.config.jax_compilation_cache_dir,
        jax.config.jax_persistent_cache_min_compile_time_secs,
    )
    try:
        cli._use_compilation_cache()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
        assert program_cache.store().folder == tmp_path / "c" / program_cache.STORE_SUBFOLDER
        program_cache.use_store(None)
        monkeypatch.setenv("JAXPUSH_COMPILATION_CACHE", "off")
        cli._use_compilation_cache()
        assert program_cache.store() is None
    finally:
        jax.config.update("jax_compilation_cache_dir", before[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])
