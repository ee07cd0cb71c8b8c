"""Dependencies run one way: the geometry core imports no consumer, the simulator imports no robot.

Layers, lowest first: ``normals/`` and ``geometry/`` (maths on arrays and tensors) <- ``envs/`` (the
simulator) <- ``robots/`` (which wraps the simulator as a backend) and every other consumer. A lower
layer that imports a higher one drags its imports along (``robots/xarm`` pulls in ``lerobot.robots``,
cameras and cv2, and registers ``--robot.type=xarm``) and makes import cycles a matter of order.

Every module under ``lerobot_normals/`` is parsed (ast, nothing is imported) and every import counts:
module level, inside functions, ``TYPE_CHECKING`` blocks and ``importlib.import_module("...")`` with a
literal name. Relative imports are resolved against the module's package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = "lerobot_normals"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

#: (importing layer, layers it must not import, why)
RULES: list[tuple[tuple[str, ...], tuple[str, ...], str]] = [
    (
        ("normals", "geometry"),
        ("envs", "policies", "robots", "scripts", "study", "ssl", "augment", "teleoperators"),
        "the geometry core imports no consumer",
    ),
    (("envs",), ("robots",), "the simulator imports no robot (robots/xarm/sim_backend.py imports the sim)"),
]


def module_name(path: Path, root: Path = ROOT) -> str:
    """``lerobot_normals/envs/xarm_insertion/sim.py`` -> ``lerobot_normals.envs.xarm_insertion.sim``."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """``(line, absolute module name)`` of every import in ``source``, wherever it stands.

    ``from a import b`` yields both ``a`` and ``a.b`` (``b`` may be a submodule); a relative import is
    resolved against ``module``'s package (``module`` itself when it is a package's ``__init__``).
    """
    package = module if is_package else module.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                if node.level - 1 > 0:
                    base_parts = base_parts[: -(node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{alias.name}") for alias in node.names if alias.name != "*"]
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and (
                (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                or (isinstance(node.func, ast.Name) and node.func.id in ("import_module", "__import__"))
            )
        ):
            found.append((node.lineno, node.args[0].value))
    return found


def in_layer(module: str, layer: str) -> bool:
    prefix = f"{PACKAGE}.{layer}"
    return module == prefix or module.startswith(prefix + ".")


def violations(root: Path = ROOT) -> list[str]:
    """One line per import statement that breaks a rule: ``path:line: importer imports imported (rule)``."""
    out: list[str] = []
    for path in sorted(root.rglob("*.py")):
        module = module_name(path, root)
        rules = [(bad, why) for layers, bad, why in RULES if any(in_layer(module, lay) for lay in layers)]
        if not rules:
            continue
        hits: dict[int, tuple[str, str]] = {}
        for line, imported in imported_modules(path.read_text(), module, path.name == "__init__.py"):
            for bad, why in rules:
                if any(in_layer(imported, lay) for lay in bad) and (
                    line not in hits or len(imported) < len(hits[line][0])
                ):
                    hits[line] = (imported, why)  # the shortest name per statement: its module
        rel = path.relative_to(root.parent).as_posix()
        out += [
            f"{rel}:{line}: {module} imports {name} ({why})" for line, (name, why) in sorted(hits.items())
        ]
    return out


def test_lower_layers_import_no_higher_layer() -> None:
    found = violations()
    assert not found, "imports against the layering (move the shared code down a layer):\n" + "\n".join(found)


def test_every_module_is_parsed_and_imports_are_seen() -> None:
    """The scan is not vacuous: it covers the layers and sees the sim's real imports."""
    modules = {module_name(p) for p in ROOT.rglob("*.py")}
    for layer in ("normals", "geometry", "envs", "robots"):
        assert any(in_layer(m, layer) for m in modules), f"no module found in {PACKAGE}/{layer}/"
    sim = ROOT / "envs" / "xarm_insertion" / "sim.py"
    seen = {name for _, name in imported_modules(sim.read_text(), module_name(sim))}
    assert "lerobot_normals.envs.rendering" in seen and "mujoco" in seen


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from lerobot_normals.robots.xarm import XArm", "lerobot_normals.robots.xarm.XArm"),
        ("def f():\n    import lerobot_normals.robots.xarm\n", "lerobot_normals.robots.xarm"),
        ("from ..robots import xarm", "lerobot_normals.robots.xarm"),
        ("from .. import robots", "lerobot_normals.robots"),
        ("import importlib\nimportlib.import_module('lerobot_normals.robots')", "lerobot_normals.robots"),
        ("if TYPE_CHECKING:\n    from lerobot_normals.robots import x\n", "lerobot_normals.robots.x"),
    ],
)
def test_import_forms_are_resolved(source: str, expected: str) -> None:
    names = {name for _, name in imported_modules(source, "lerobot_normals.envs.sim")}
    assert expected in names
    assert any(in_layer(n, "robots") for n in names)


def test_a_violation_is_reported(tmp_path: Path) -> None:
    """A function-level import of a consumer in a fake geometry core is caught, with its line."""
    root = tmp_path / PACKAGE
    (root / "normals").mkdir(parents=True)
    (root / "normals" / "__init__.py").write_text("")
    (root / "normals" / "ok.py").write_text("import numpy\nfrom lerobot_normals.normals import codec\n")
    (root / "normals" / "bad.py").write_text("def f():\n    from ..envs.rendering import CameraRenderer\n")
    (root / "envs").mkdir()
    (root / "envs" / "sim.py").write_text("from lerobot_normals.normals import codec\n")
    assert violations(root) == [
        f"{PACKAGE}/normals/bad.py:2: {PACKAGE}.normals.bad imports {PACKAGE}.envs.rendering "
        "(the geometry core imports no consumer)"
    ]


def test_constants_import_nothing() -> None:
    """``lerobot_normals/constants.py`` may be imported by any layer because it imports nothing."""
    path = ROOT / "constants.py"
    assert imported_modules(path.read_text(), module_name(path)) == []


def test_fileio_imports_nothing_of_the_project() -> None:
    """``lerobot_normals/fileio.py`` (atomic writes) serves every layer, the geometry core included."""
    path = ROOT / "fileio.py"
    found = [name for _, name in imported_modules(path.read_text(), module_name(path))]
    assert found and not [name for name in found if name.startswith(PACKAGE)]
