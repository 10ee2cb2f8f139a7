"""The package's layers import only downwards (issue 9), read with ``ast`` over every module.

Order, lowest first: ``core`` (physics) < ``control``, ``sim`` (ROS-free real-time logic and the
simulated world, side by side) < ``ros`` (rclpy plumbing) < ``recording`` < ``nodes`` <
``commands``. Every import counts, also those inside functions, relative or absolute, and module
names handed to ``importlib.import_module`` as string constants.

And no module is over :data:`MAX_LINES` lines unless it is one idea, said in
:data:`LONG_MODULES` with its reason (issue 9: "no module over about 600 lines unless it is one
idea").
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = "orthosis_ros"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE
LAYERS = ("core", "control", "sim", "ros", "recording", "nodes", "commands")
#: what each layer may import of the package (besides the top-level ``orthosis_ros`` itself)
ALLOWED: dict[str, set[str]] = {
    "core": {"core"},
    "control": {"core", "control"},
    "sim": {"core", "sim"},  # never control: the simulation shares no code path with it
    "ros": {"core", "ros"},
    "recording": {"core", "ros", "recording"},
    "nodes": {"core", "control", "sim", "ros", "recording", "nodes"},
    "commands": set(LAYERS),
}
#: third-party roots a layer must not import
FORBIDDEN_EXTERNAL: dict[str, set[str]] = {
    "core": {"rclpy"},
    "control": {"rclpy"},
    "sim": {"rclpy"},
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """Absolute names of every module ``source`` (the text of ``module``) imports."""
    pkg = module if is_package else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.add(target)
            # ``from pkg import sub`` imports the submodule pkg.sub
            out.update(f"{target}.{a.name}" for a in node.names)
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            out.add(node.args[0].value)
    return out


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    """The imports of ``module`` that break the layer order, as readable lines."""
    parts = module.split(".")
    if len(parts) < 2 or parts[1] not in LAYERS:
        return []
    layer = parts[1]
    bad = []
    for name in sorted(imported_modules(source, module, is_package)):
        root, _, rest = name.partition(".")
        if root == PACKAGE and rest:
            target = rest.split(".")[0]
            if target in LAYERS and target not in ALLOWED[layer]:
                bad.append(f"{module} imports {name} ({layer} may import only "
                           f"{sorted(ALLOWED[layer])})")
        elif root in FORBIDDEN_EXTERNAL.get(layer, ()):
            bad.append(f"{module} imports {name} ({layer} never imports {root})")
    return bad


def _modules():
    return sorted(ROOT.rglob("*.py"))


def test_the_package_root_holds_only_the_layers():
    modules = {p.name for p in ROOT.glob("*.py")}
    assert modules == {"__init__.py"}, f"flat modules beside the layers: {sorted(modules)}"
    assert {p.name for p in ROOT.iterdir() if p.is_dir() and p.name != "__pycache__"} \
        == set(LAYERS)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_module_imports_only_lower_layers(path):
    assert violations(path.read_text(), _module_name(path), path.name == "__init__.py") == []


@pytest.mark.parametrize("module, source, expected", [
    ("orthosis_ros.core.x", "from ..control.assist import AssistController",
     "orthosis_ros.core.x imports orthosis_ros.control.assist"),
    ("orthosis_ros.core.x", "import rclpy", "never imports rclpy"),
    ("orthosis_ros.sim.x", "from orthosis_ros.control import safety",
     "orthosis_ros.sim.x imports orthosis_ros.control"),
    ("orthosis_ros.control.x", "def f():\n    from ..ros.msg_conv import KNEE_NAMES",
     "orthosis_ros.control.x imports orthosis_ros.ros.msg_conv"),
    ("orthosis_ros.sim.x", "from rclpy.node import Node", "never imports rclpy"),
    ("orthosis_ros.nodes.x", "from ..commands.bringup import RECORD_TOPICS",
     "imports orthosis_ros.commands.bringup"),
    ("orthosis_ros.recording.x", "importlib.import_module('orthosis_ros.commands.cli')",
     "imports orthosis_ros.commands.cli"),
    ("orthosis_ros.control.x", "from ..nodes import sim_driver",
     "imports orthosis_ros.nodes.sim_driver"),
])
def test_checker_catches_imports_against_the_order(module, source, expected):
    # the check itself must be able to fail: each line here breaks one rule
    found = violations(source, module)
    assert any(expected in v for v in found), found


def test_checker_allows_the_order():
    assert violations("from ..core.gait import evaluate_gait\nimport numpy",
                      "orthosis_ros.sim.plant") == []
    assert violations("from ..control.assist import AssistController\n"
                      "from ..sim.plant import KneePlant\nfrom ..ros import topics",
                      "orthosis_ros.nodes.x") == []


#: modules of the package that are test support, never imported by the runtime (issue 9)
TEST_SUPPORT = ("orthosis_ros.ros.domain_leases",)


def test_no_runtime_module_imports_test_support():
    users = {_module_name(p): sorted(imported_modules(p.read_text(), _module_name(p),
                                                      p.name == "__init__.py")
                                     & set(TEST_SUPPORT)) for p in _modules()}
    assert {m: found for m, found in users.items() if found and m not in TEST_SUPPORT} == {}
    for module in TEST_SUPPORT:
        path = ROOT.parent.joinpath(*module.split(".")).with_suffix(".py")
        assert path.read_text().startswith('"""Test support'), f"{path}: say it is for tests"


#: the most lines a module of the package may have unless it is in :data:`LONG_MODULES`
MAX_LINES = 600
#: modules allowed over MAX_LINES (path under the package -> why: the one idea it is, or that
#: its split is pending). An entry that is no longer over the limit fails too: remove it then.
LONG_MODULES: dict[str, str] = {
    "core/fourbar.py": "one idea: the geared four-bar's closed-form kinematics (paper eqs. "
                       "14-16), design, position, derivatives, dead points, transmission, "
                       "torque saving, each vectorised over a GA population",
    "core/optimizer.py": "one idea: the four-bar design problem, objective and normalised "
                         "constraints under Deb's rule, scored over a population by one "
                         "kernel (numpy or compiled); its points, config and check are apart",
    "ros/param_file.py": "one idea: a ros2 params file read as rcl reads it and checked "
                         "against the nodes' tables before anything starts",
}


def too_long(line_counts: dict[str, int], allowed: dict[str, str],
             max_lines: int = MAX_LINES) -> list[str]:
    """The modules over ``max_lines`` without a reason in ``allowed``, and the entries of
    ``allowed`` that are not over it (or gone), as readable lines."""
    out = [f"{path}: {n} lines, over {max_lines}: split it by idea, or add it to LONG_MODULES "
           "with the one idea it is" for path, n in sorted(line_counts.items())
           if n > max_lines and path not in allowed]
    out += [f"{path}: in LONG_MODULES but {line_counts.get(path, 0)} lines (at most "
            f"{max_lines} or gone): remove the entry" for path in sorted(allowed)
            if line_counts.get(path, 0) <= max_lines]
    return out


def test_no_module_over_the_limit_unless_it_is_one_idea():
    counts = {str(p.relative_to(ROOT)): len(p.read_text().splitlines()) for p in _modules()}
    assert too_long(counts, LONG_MODULES) == []
    assert all(reason.strip() for reason in LONG_MODULES.values())


def test_size_checker_can_fail():
    assert too_long({"core/a.py": 601, "core/b.py": 600}, {}) == [
        "core/a.py: 601 lines, over 600: split it by idea, or add it to LONG_MODULES with the "
        "one idea it is"]
    assert too_long({"core/a.py": 601}, {"core/a.py": "one idea"}) == []
    stale = too_long({"core/a.py": 400}, {"core/a.py": "one idea", "core/gone.py": "x"})
    assert [line.split(":")[0] for line in stale] == ["core/a.py", "core/gone.py"]
