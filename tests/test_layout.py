"""The layers of the package (README, "What is modelled"): data flows one way, from the model
file to the physics to the drivers.  Checked on the import statements of every module."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cmsr_fmu"
PHYSICS = ("rotations", "derivatives", "plate", "constraints", "components", "system", "integrator", "config",
           "cache")
DRIVERS = ("cli", "fmu", "studies", "plots", "snapshots")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """The ``cmsr_fmu`` modules a file imports (relative imports resolved)."""
    package = module_name(path).split(".") if path.name == "__init__.py" else module_name(path).split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.startswith("cmsr_fmu")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1])
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            if target.startswith("cmsr_fmu"):
                found.add(target)
                found |= {f"{target}.{alias.name}" for alias in node.names}
    return found


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def layer(name: str) -> str:
    return name.split(".")[1] if "." in name else ""


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_imports_follow_the_layers(path):
    name = module_name(path)
    own = layer(name)
    used = {layer(m) for m in imports(path)} - {own, ""}
    if own in PHYSICS:
        above = used & {*DRIVERS, "analysis", "simulation", "outputs", "variables"}
        assert not above, f"{name} (physics) imports the layers above it: {sorted(above)}"
    if own != "cli" and name != "cmsr_fmu.__main__":
        assert "cli" not in used, f"{name} imports the command line"
    if own == "analysis":
        assert not used & set(DRIVERS), f"{name} (analysis, numerics only) imports {sorted(used & set(DRIVERS))}"


def test_the_import_reader_sees_relative_and_absolute_imports():
    cli_analysis = imports(PACKAGE / "cli" / "analysis.py")
    assert {"cmsr_fmu.analysis", "cmsr_fmu.analysis.linear", "cmsr_fmu.system"} <= cli_analysis
    assert "cmsr_fmu.analysis.equilibrium" in imports(PACKAGE / "simulation.py")
    assert "cmsr_fmu.fmu.build" in imports(PACKAGE / "studies" / "sweep.py")


def test_the_wheel_ships_every_subpackage():
    """pyproject.toml lists its packages by hand: a subpackage missing there is missing from a
    `pip install .` (cmsr_fmu.control was, while the tests, importing from the clone, passed)."""
    import tomllib

    listed = set(tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    on_disk = {".".join(p.parent.relative_to(PACKAGE.parent).parts) for p in PACKAGE.rglob("__init__.py")}
    assert on_disk - listed == set(), f"pyproject.toml [tool.setuptools] packages lacks {sorted(on_disk - listed)}"
