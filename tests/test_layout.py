"""The package's layers: each module imports only its own sub-package and the layers below
it, the library never imports the app layer, and the top-level names users import exist."""

import ast
from pathlib import Path

from helpers import lowest_pins

import mlvjax

PACKAGE = Path(mlvjax.__file__).parent
# lower number = lower layer; the private top-level helpers (_checks, _io, ...) are layer 0
LAYERS = {"": 0, "model": 1, "solve": 2, "theory": 3, "design": 4, "scan": 4, "app": 5}


def _imports(path: Path) -> list[str]:
    """The mlvjax sub-packages a module imports ("" for the top-level private modules)."""
    rel = path.relative_to(PACKAGE).parts
    here = rel[:-1]  # the module's package, relative to mlvjax
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = here[: len(here) - (node.level - 1)] if node.level > 1 else here
            target = (base + tuple((node.module or "").split("."))) if node.module else base
            names = [a.name for a in node.names]
            target = target if node.module else base + (names[0],)
            out.append(target[0] if target and target[0] in LAYERS else "")
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            mods = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
            )
            for m in mods:
                if m.startswith("mlvjax."):
                    part = m.split(".")[1]
                    out.append(part if part in LAYERS else "")
    return out


def test_no_module_imports_a_layer_above_it_or_a_sibling_layer():
    bad = []
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE).parts
        if rel == ("__init__.py",):
            continue  # the top-level namespace re-exports every layer
        own = rel[0] if len(rel) > 1 else ""
        for target in _imports(path):
            if target != own and (
                LAYERS[target] >= LAYERS[own] and own != "" or own == "" and target != ""
            ):
                bad.append(f"{'/'.join(rel)} imports mlvjax.{target}")
    assert not bad, bad


def test_the_library_never_imports_the_app_layer_and_pyplot_is_not_loaded():
    import subprocess
    import sys

    code = (
        "import sys, mlvjax; import mlvjax.theory, mlvjax.design, mlvjax.scan; "
        "print(any(m.startswith('mlvjax.app') for m in sys.modules), "
        "'matplotlib.pyplot' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_top_level_names():
    for name in (
        "Vehicle",
        "ReducedVehicle",
        "GeneralVehicle",
        "FourierRotor",
        "PiecewiseLinearRotor",
        "FunctionRotor",
        "ZeroRotor",
        "simulate",
        "Solution",
        "SolverSettings",
        "BatchSettings",
        "PhiForm",
        "ThetaForm",
        "GeneralForm",
        "FullForm",
        "EnergyForm",
        "fixed_points",
        "u_turns",
        "separatrices",
        "asymptotics",
        "energy_level",
        "lagrange",
        "presets",
        "model",
        "solve",
        "theory",
        "design",
        "scan",
        "__version__",
    ):
        assert hasattr(mlvjax, name), name
    # the equations' parts live in mlvjax.model, not at the top level
    for name in ("B_matrix", "Phi_functions", "theta_vector_field", "normals", "tangents"):
        assert name not in mlvjax.__all__ and hasattr(mlvjax.model, name), name
    assert sorted(mlvjax.__all__) == sorted(set(mlvjax.__all__))
    assert all(hasattr(mlvjax, name) for name in mlvjax.__all__)
    # sub-packages are not shadowed by functions of the same name
    import types

    for name in ("model", "solve", "theory", "design", "scan"):
        assert isinstance(getattr(mlvjax, name), types.ModuleType), name
    assert callable(mlvjax.scan.scan) and callable(mlvjax.solve.simulate)


def test_names_first_used_inside_a_trace_leave_no_tracer_in_the_modules():
    """A name first used inside a traced function imports its sub-package during that
    trace; the module-level arrays of the import (the default settings' tolerances, the
    presets) must be concrete, not tracers of that trace: later traces would close over
    them, and their programs then expect arguments a cached call does not pass (a jitted
    gradient after a jitted forward solve failed on its second call)."""
    import subprocess
    import sys

    code = """
import sys, jax, mlvjax
jax.jit(lambda x: [getattr(mlvjax, name) for name in mlvjax.__all__] and x)(1.0)
found = []
for name, module in list(sys.modules.items()):
    if name.split(".")[0] == "mlvjax":
        for key, value in vars(module).items():
            held = [value, getattr(value, "__defaults__", 0), getattr(value, "__kwdefaults__", 0)]
            if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(held)):
                found.append(f"{name}.{key}")
print(found)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_the_command_line_parses_without_jax_and_float64_holds_for_jax_imported_after():
    """``mlvjax --help`` builds its parser without importing JAX or matplotlib (both are
    imported when a command runs), and JAX imported after mlvjax is float64 with one CPU
    device per core, from the environment mlvjax set."""
    import os
    import subprocess
    import sys

    code = (
        "import sys; from mlvjax.app import cli; cli.build_parser().format_help(); "
        "print('jax' in sys.modules, 'matplotlib' in sys.modules); "
        "import jax, jax.numpy as jnp; print(jnp.zeros(1).dtype, len(jax.devices()))"
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "MLVJAX_CPU"))}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    assert out.stdout.split() == ["False", "False", "float64", str(len(os.sched_getaffinity(0)))]


def test_the_lowest_versions_ci_installs_are_the_stated_lower_bounds():
    """.ci/lowest.txt pins every direct dependency of the core and test installs at the
    lower bound pyproject.toml states, so that CI's lowest leg tests what the ranges claim."""
    import tomllib

    from packaging.requirements import Requirement

    root = PACKAGE.parent
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    bounds = {}
    for line in project["dependencies"] + project["optional-dependencies"]["test"]:
        req = Requirement(line)
        (low,) = [s.version for s in req.specifier if s.operator == ">="]
        bounds[req.name] = low
    assert lowest_pins() == bounds
