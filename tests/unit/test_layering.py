"""The import rules of docs/design.md §5, checked on the AST of every module of jaxpush/."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "jaxpush"

LAYERS = {
    "jaxpush._types": 0,
    "jaxpush.config": 0,
    "jaxpush.tree": 0,
    "jaxpush.progress": 0,
    "jaxpush.threads": 0,
    "jaxpush.compiling": 0,
    "jaxpush.program_cache": 0.5,  # its programs compile with jaxpush.compiling's options
    # NumPy-only series and jax-only small linear algebra, below hydro.
    "jaxpush.sim.wall_series": 0,
    "jaxpush.sim.smallmat": 0,
    "jaxpush.rbf": 1,
    "jaxpush.geometry": 1,
    "jaxpush.sim.hydro": 1,
    "jaxpush.sim.params": 1,
    "jaxpush.sim.friction": 1,
    "jaxpush.sim.adler": 1,
    "jaxpush.sim.mobility": 1.4,
    "jaxpush.sim.mobility_table": 1.5,
    "jaxpush.sim.gains": 1.6,
    "jaxpush.data": 1,
    "jaxpush.model": 2,
    "jaxpush.qp": 2,
    # bezier at L2 (trajectories and the planner use it); adapt at L2 (control uses it).
    "jaxpush.bezier": 2,
    "jaxpush.adapt": 2,
    "jaxpush.sim.plant": 2,
    "jaxpush.sim.camera": 2,
    # Bézier trajectories evaluate with jaxpush.bezier (L2).
    "jaxpush.trajectories": 3,
    "jaxpush.fit": 3,
    "jaxpush.io": 3,
    "jaxpush.host": 3.5,  # the machine record of every result (reads /proc through io)
    "jaxpush.control": 3,
    "jaxpush.sim.rollout": 3,
    # A package takes its layer L; its modules are ordered inside [L, L + 1), and
    # its __init__ (which re-exports them) sits above all of them.
    "jaxpush.plan.config": 3.0,
    "jaxpush.plan.maps": 3.0,
    "jaxpush.plan.reference": 3.0,
    "jaxpush.plan.metrics": 3.1,
    "jaxpush.plan.smooth": 3.1,
    "jaxpush.plan.rrt": 3.2,
    "jaxpush.plan": 3.3,
    "jaxpush.vision.frame": 3.0,
    "jaxpush.vision.calibration": 3.0,
    "jaxpush.vision.rendering": 3.1,
    "jaxpush.vision.detection": 3.1,
    "jaxpush.vision.tracking": 3.2,
    "jaxpush.vision.occupancy": 3.2,
    "jaxpush.vision": 3.3,
    "jaxpush.sim.calibrate": 3,
    "jaxpush.hardware.drivers": 4.0,
    "jaxpush.hardware.cameras": 4.0,
    "jaxpush.hardware.files": 4.0,
    "jaxpush.hardware.log": 4.0,
    "jaxpush.hardware.tick": 4.0,
    "jaxpush.hardware.field": 4.1,
    "jaxpush.hardware.serial": 4.1,
    "jaxpush.hardware.inject": 4.1,
    "jaxpush.hardware.safety": 4.1,
    "jaxpush.hardware.loop": 4.2,
    "jaxpush.hardware.replay": 4.3,
    "jaxpush.hardware.sim_rig": 4.3,
    "jaxpush.hardware": 4.5,
    # Collection drives episodes through sim.rollout (L3).
    "jaxpush.sim.collect": 4,
    "jaxpush.sweep": 5,
    "jaxpush.oracle": 3,
    "jaxpush.episode": 4,
    "jaxpush.pipeline": 5,
    "jaxpush.tune": 5,
    "jaxpush.plots": 4,
    "jaxpush.report": 0,
    # The benchmark measures the whole stack (episodes, sweeps, fits, the rig's tick): above
    # the pipeline, below the commands that write its files.
    "jaxpush.bench.sizes": 6.0,
    "jaxpush.bench.machine": 6.0,
    "jaxpush.bench.rig": 6.0,
    "jaxpush.bench.tick": 6.1,
    "jaxpush.bench.throughput": 6.1,
    "jaxpush.bench.fit": 6.1,
    "jaxpush.bench.memory": 6.1,
    "jaxpush.bench.scaling": 6.1,
    "jaxpush.bench.main_job": 6.1,
    "jaxpush.bench.targets": 6.1,
    "jaxpush.bench.compare": 6.1,
    "jaxpush.bench.report": 6.2,
    "jaxpush.bench.worker": 6.2,
    "jaxpush.bench.suite": 6.2,
    "jaxpush.bench": 6.5,
    "jaxpush.commands.run": 7.0,
    "jaxpush.commands.bench": 7.0,
    "jaxpush.commands.fit": 7.0,
    "jaxpush.commands.plan": 7.0,
    "jaxpush.commands.calibrate": 7.0,
    "jaxpush.commands.sweep": 7.1,
    "jaxpush.commands.reproduce": 7.2,
    "jaxpush.commands": 7.3,
    "jaxpush.cli": 8,
}
# Package markers import nothing heavy and may be imported by anyone.
NEUTRAL = {"jaxpush", "jaxpush.sim"}
# Each rule names modules or packages; a package's rule covers every module inside it.
SIM_FORBIDDEN = {"jaxpush.model", "jaxpush.fit", "jaxpush.adapt", "jaxpush.control", "jaxpush.plan"}
CV2_ALLOWED = {"jaxpush.vision", "jaxpush.hardware", "jaxpush.io"}
NO_JAX = {"jaxpush.vision"}
FILE_IO_ALLOWED = {
    "jaxpush.hardware",
    "jaxpush.sweep",
    "jaxpush.cli",
    "jaxpush.io",
    "jaxpush.commands",
}


def within(mod: str, names: set[str]) -> bool:
    """``mod`` is one of ``names`` or lies inside one of them (a package)."""
    return any(mod == n or mod.startswith(n + ".") for n in names)


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(path: Path) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    me = module_name(path)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = me.split(".")
                if not path.name == "__init__.py":
                    base = base[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((mod, node.lineno))
            for a in node.names:
                out.append((f"{mod}.{a.name}", node.lineno))
    return out


def resolve(mod: str) -> str | None:
    """The most specific layered jaxpush module that ``mod`` refers to."""
    parts = mod.split(".")
    for i in range(len(parts), 0, -1):
        cand = ".".join(parts[:i])
        if cand in LAYERS:
            return cand
    return None


MODULES = sorted(PKG.rglob("*.py"))


def test_every_module_has_a_layer():
    missing = [
        module_name(p) for p in MODULES if module_name(p) not in LAYERS | dict.fromkeys(NEUTRAL)
    ]
    assert not missing, f"modules without a layer (docs/design.md §5): {missing}"


def layer_violations(me: str, imports: list[tuple[str, int]]) -> list[str]:
    """Imports of module ``me`` that break the layer rules: (module, line) → messages."""
    errors = []
    for mod, line in imports:
        target = resolve(mod)
        if target is None or target == me:
            continue
        if LAYERS[target] >= LAYERS[me]:
            errors.append(f"{me}:{line} imports {target} (L{LAYERS[target]}) from L{LAYERS[me]}")
        if me.startswith("jaxpush.sim.") and within(target, SIM_FORBIDDEN):
            errors.append(f"{me}:{line}: the simulator must not import {target}")
        if me == "jaxpush.control" and within(target, {"jaxpush.sim"}):
            errors.append(f"{me}:{line}: the controller must not import the simulator")
    return errors


def library_violations(me: str, imports: list[tuple[str, int]]) -> list[str]:
    """Imports of cv2 outside CV2_ALLOWED and of jax inside NO_JAX."""
    errors = []
    for mod, line in imports:
        if within(mod, {"cv2"}) and not within(me, CV2_ALLOWED):
            errors.append(f"{me}:{line} imports cv2")
        if within(mod, {"jax"}) and within(me, NO_JAX):
            errors.append(f"{me}:{line} imports jax")
    return errors


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_imports_go_downward(path):
    me = module_name(path)
    if me in NEUTRAL:
        return
    errors = layer_violations(me, imported_modules(path))
    assert not errors, "\n".join(errors)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_cv2_and_jax_rules(path):
    errors = library_violations(module_name(path), imported_modules(path))
    assert not errors, "\n".join(errors)


def test_packages_keep_their_layer():
    """A package's modules lie in [L, L + 1) of its layer L, and its __init__ above them."""
    packages = {module_name(p) for p in MODULES if p.name == "__init__.py"} - NEUTRAL
    for pkg in packages:
        inner = {m: v for m, v in LAYERS.items() if m.startswith(pkg + ".")}
        assert inner, f"{pkg}: a package without layered modules"
        assert all(int(v) == int(LAYERS[pkg]) for v in inner.values()), (pkg, inner)
        assert LAYERS[pkg] > max(inner.values()), (pkg, LAYERS[pkg], inner)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_no_environment_mutation_at_import(path):
    text = path.read_text()
    me = module_name(path)
    if not within(me, FILE_IO_ALLOWED):
        assert "XLA_FLAGS" not in text or "os.environ[" not in text, f"{me} sets XLA_FLAGS"


def direct_jits(path: Path) -> list[int]:
    """Lines that compile with ``jax.jit`` or ``eqx.filter_jit`` themselves (decorated,
    called or imported) instead of through ``jaxpush.compiling``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in ("jit", "filter_jit"):
            if isinstance(node.value, ast.Name) and node.value.id in ("jax", "eqx", "equinox"):
                out.append(node.lineno)
        if isinstance(node, ast.ImportFrom) and node.module in ("jax", "equinox"):
            if any(a.name in ("jit", "filter_jit") for a in node.names):
                out.append(node.lineno)
    return out


EXPERIMENTS = sorted((ROOT / "experiments").glob("*.py"))


@pytest.mark.parametrize("path", MODULES + EXPERIMENTS, ids=lambda p: p.stem)
def test_programs_compile_through_compiling(path):
    """One set of XLA options for every program (docs/design.md §4): a second ``jax.jit``
    of the same computation would otherwise round differently."""
    if path == PKG / "compiling.py":
        return
    lines = direct_jits(path)
    assert not lines, f"{path.name}:{lines} jits directly; use jaxpush.compiling"


def test_direct_jit_rule_flags_each_form(tmp_path):
    fake = tmp_path / "m.py"
    fake.write_text(
        "import jax, equinox as eqx\nfrom jax import jit\n@eqx.filter_jit\ndef f(x): return x\n"
        "g = jax.jit(f)\nh = jax.vmap(f)\n"
    )
    assert direct_jits(fake) == [2, 3, 5]


# Calls that touch the file system. Only FILE_IO_ALLOWED modules may make them; every other
# module hands bytes or objects to jaxpush.io.
FILE_CALLS = {
    "open",
    "read_text",
    "write_text",
    "read_bytes",
    "write_bytes",
    "mkdir",
    "unlink",
    "rename",
    "replace",
    "savez",
    "savetxt",
    "loadtxt",
    "savefig",
    "imread",
    "imwrite",
    "rmtree",
    "mkstemp",
}


def file_calls(path: Path) -> list[tuple[str, int]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name in FILE_CALLS:
                # str.replace / str.rename with a string receiver are not file calls
                if name == "replace" and isinstance(f, ast.Attribute):
                    if not (isinstance(f.value, ast.Name) and f.value.id == "os"):
                        continue
                out.append((name, node.lineno))
            if name == "load" and isinstance(f, ast.Attribute):
                if isinstance(f.value, ast.Name) and f.value.id in ("np", "numpy"):
                    out.append(("np.load", node.lineno))
    return out


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_file_io_only_where_allowed(path):
    me = module_name(path)
    if within(me, FILE_IO_ALLOWED):
        return
    calls = file_calls(path)
    assert not calls, f"{me} touches files ({calls}); write through jaxpush.io"


def test_file_io_rule_flags_a_write(tmp_path):
    fake = tmp_path / "m.py"
    fake.write_text("from pathlib import Path\nPath('x').write_text('y')\n")
    assert file_calls(fake) == [("write_text", 2)]


def test_detects_a_violation(tmp_path):
    """The checker itself must fail on an upward import (a test that cannot fail is a defect)."""
    fake = PKG / "geometry.py"
    tree_imports = imported_modules(fake)
    bad = tree_imports + [("jaxpush.control", 1)]
    me = "jaxpush.geometry"
    flagged = [m for m, _ in bad if (t := resolve(m)) and t != me and LAYERS[t] >= LAYERS[me]]
    assert flagged == ["jaxpush.control"]


def test_package_rules_cover_every_module_inside():
    """The cv2, jax and simulator rules name packages; a file deep inside is still bound."""
    assert library_violations("jaxpush.vision.detection", [("jax.numpy", 3)])
    assert library_violations("jaxpush.plan.maps", [("cv2", 3)])
    assert not library_violations("jaxpush.vision.rendering", [("cv2", 3), ("jaxtyping", 4)])
    assert layer_violations("jaxpush.sim.plant", [("jaxpush.plan.maps.sdf", 5)])
    # inside a package: a module may not import a sibling at its own sub-layer or above
    assert layer_violations("jaxpush.plan.maps", [("jaxpush.plan.rrt.plan", 7)])
    assert layer_violations("jaxpush.vision.detection", [("jaxpush.vision", 7)])
    assert not layer_violations("jaxpush.plan.rrt", [("jaxpush.plan.maps.sdf", 7)])


def test_vision_imports_without_jax():
    """At run time too: the rig's vision loop never pays for (or depends on) jax."""
    code = "import sys, jaxpush.vision; print(sorted(m for m in sys.modules if m == 'jax'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
