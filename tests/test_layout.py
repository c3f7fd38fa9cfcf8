"""The package's layers: each module imports only its own sub-package and the layers below
it, the library never imports the app layer, and the top-level names users import exist."""

import ast
from pathlib import Path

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
    # sub-packages are not shadowed by functions of the same name
    import types

    for name in ("model", "solve", "theory", "design", "scan"):
        assert isinstance(getattr(mlvjax, name), types.ModuleType), name
    assert callable(mlvjax.scan.scan) and callable(mlvjax.solve.simulate)
