"""The package's layers, read from its source: imports flow one way, and a function-level
import is only ever one of an optional heavy dependency.

    core  <  data  <  io  <  ros, sim  <  apps

A module may import its own layer and the layers below it; `ros` and `sim` are siblings
that never import each other. `ros` is the ROS wiring: each of its modules imports rclpy or
a ROS message package (but the few that must load before rclpy, `ROS_WITHOUT_RCLPY`), and
nothing below it (core, data, io, sim) imports one, not even in a function. Nothing here
imports the modules: the source is parsed, so a wrong import is found even where it sits in
a function that no test calls.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "axbycz_calib"
RANK = {"core": 0, "data": 1, "io": 2, "ros": 3, "sim": 3, "apps": 4}
LAYERS = tuple(RANK)
# What a function may import lazily: optional or heavy dependencies that the code must be
# importable without (rclpy and the ROS message packages exist only where ROS does).
OPTIONAL_TOP = {
    "rclpy", "tf2_msgs", "geometry_msgs", "std_srvs", "diagnostic_msgs", "rcl_interfaces", "rosgraph_msgs",
    "builtin_interfaces", "std_msgs", "matplotlib", "mcap", "mcap_ros2", "apsw",
}
# Package modules that stand for such a dependency: `ros.node` and `ros.publish` import rclpy
# at their top, and the console scripts load them lazily to say in one line that it is missing.
OPTIONAL_MODULES = {"axbycz_calib.ros.node", "axbycz_calib.ros.publish"}
# And the modules loaded only when there is work: the package's public API (its math) on
# first use, the replay once `axbycz_offline`'s command line is parsed (``--help`` loads no numpy).
OPTIONAL_MODULES |= {"axbycz_calib.core.cell", "axbycz_calib.core.crossval", "axbycz_calib.core.points",
                     "axbycz_calib.core.residuals", "axbycz_calib.core.solver", "axbycz_calib.apps.offline"}
# And what a plain replay's start-up leaves out (`axbycz_offline` on a bag, the solve, its
# summary): scipy.special (about 0.3 s; `core.chi2` loads it for a level outside its table),
# tqdm (a progress bar on a terminal), xml.sax.saxutils (it loads urllib and ssl: a xacro file
# written), and the code of --verify, a cell, --previous and --tf-bag.
OPTIONAL_MODULES |= {"scipy.special", "tqdm", "xml.sax.saxutils", "axbycz_calib.apps.offline_verify",
                     "axbycz_calib.apps.offline_cell", "axbycz_calib.io.compare",
                     "axbycz_calib.io.bag_writer", "axbycz_calib.io.reference"}
# ROS itself: rclpy and the message packages.
ROS_TOP = {"rclpy", "tf2_msgs", "geometry_msgs", "std_srvs", "diagnostic_msgs", "rcl_interfaces", "rosgraph_msgs",
           "builtin_interfaces", "std_msgs", "visualization_msgs"}
# The modules of `ros` that import no ROS package, each for its reason.
ROS_WITHOUT_RCLPY = {
    "__init__.py": "the console scripts: install the signal handlers, then load rclpy (one line where it is missing)",
    "__main__.py": "python -m axbycz_calib.ros: the console script",
    "signals.py": "a clean stop: installed before rclpy is loaded (a Ctrl-C while it loads)",
    "domain.py": "picks ROS_DOMAIN_ID before rclpy starts (the demo, the tests, the node benchmark)",
}


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _layer(path: Path) -> str | None:
    rel = path.relative_to(PACKAGE).parts
    return rel[0] if len(rel) > 1 else None


def _package_imports(tree: ast.AST, path: Path) -> list[tuple[int, str]]:
    """(line, imported axbycz_calib module path) of every import in the file."""
    out = []
    here = path.relative_to(PACKAGE.parent).with_suffix("").parts
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "axbycz_calib"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = list(here[: len(here) - node.level])
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "axbycz_calib":
                continue
            if mod == "axbycz_calib" or mod.count(".") == 1 and mod.split(".")[1] in LAYERS:
                # `from axbycz_calib.io import result`: the names are modules of that package
                out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, mod))
    return out


def test_the_package_is_layered():
    """Every module but the package's own __init__ sits in one of the layers."""
    flat = [p.name for p in _modules() if _layer(p) is None and p.name != "__init__.py"]
    assert flat == []
    assert {p.relative_to(PACKAGE).parts[0] for p in _modules() if _layer(p)} == set(LAYERS)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_flow_down_the_layers(path):
    layer = _layer(path)
    tree = ast.parse(path.read_text(), str(path))
    wrong = []
    for line, mod in _package_imports(tree, path):
        parts = mod.split(".")
        if layer is None:  # the package __init__: the public API, from the core layer only
            if len(parts) < 2 or parts[1] != "core":
                wrong.append(f"line {line}: {mod}")
            continue
        if len(parts) < 2 or parts[1] not in RANK:
            wrong.append(f"line {line}: {mod} (not a layer: import from a layer's module)")
            continue
        target = parts[1]
        if target != layer and RANK[target] >= RANK[layer]:
            wrong.append(f"line {line}: {layer} imports {mod}")
    assert wrong == [], f"{path.relative_to(PACKAGE)}: " + "; ".join(wrong)


def _lazy_imports(tree: ast.AST) -> list[str]:
    """'line N: module' of every import inside a function that is not an optional dependency."""
    lazy = set()
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                names = ["rclpy" if a.name in OPTIONAL_MODULES else a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = "." if node.level else (node.module or "")
                names = ["rclpy" if base in OPTIONAL_MODULES or f"{base}.{a.name}" in OPTIONAL_MODULES else base
                         for a in node.names]
            else:
                continue
            lazy.update(f"line {node.lineno}: {n}" for n in names if n.split(".")[0] not in OPTIONAL_TOP)
    return sorted(lazy)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_function_level_imports_are_optional_dependencies_only(path):
    lazy = _lazy_imports(ast.parse(path.read_text(), str(path)))
    assert lazy == [], f"{path.relative_to(PACKAGE)} imports inside functions: " + "; ".join(lazy)


def test_the_checker_sees_a_wrong_import():
    """The walker itself: an upward import and a lazy one are both caught."""
    src = "from axbycz_calib.apps.demo import run\n\ndef f():\n    import yaml\n"
    tree = ast.parse(src)
    fake = PACKAGE / "core" / "fake.py"
    assert _package_imports(tree, fake) == [(1, "axbycz_calib.apps.demo")]
    assert _lazy_imports(tree) == ["line 4: yaml"]
    assert _lazy_imports(ast.parse("def f():\n    import rclpy\n    from matplotlib import pyplot\n")) == []
    assert _lazy_imports(ast.parse("def f():\n    from axbycz_calib.ros import node\n")) == []
    lazy_client = ast.parse("def f():\n    from axbycz_calib.ros import client\n")
    assert _lazy_imports(lazy_client) == ["line 2: axbycz_calib.ros"]
    rel = ast.parse("from ..io import result\nfrom . import lie\n")
    assert _package_imports(rel, fake) == [(1, "axbycz_calib.io.result"), (2, "axbycz_calib.core.lie")]


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_import_by_name(path):
    """`importlib.import_module` / `__import__` would hide an import from the checks above."""
    tree = ast.parse(path.read_text(), str(path))
    calls = [
        node.lineno for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and (getattr(node.func, "attr", None) == "import_module" or getattr(node.func, "id", None) == "__import__")
    ]
    assert calls == [], f"{path.relative_to(PACKAGE)}: import by name at line(s) {calls}"


def _ros_imports(tree: ast.AST) -> list[str]:
    """'line N: package' of every import of a ROS package (rclpy or a message package), at
    any level."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names = [node.module or ""]
        else:
            continue
        found += [f"line {node.lineno}: {n}" for n in names if n.split(".")[0] in ROS_TOP]
    return found


@pytest.mark.parametrize("path", [p for p in _modules() if _layer(p) in ("core", "data", "io", "sim")],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_nothing_below_ros_imports_ros(path):
    """The data path, the files and the simulator run where ROS is not installed."""
    found = _ros_imports(ast.parse(path.read_text(), str(path)))
    assert found == [], f"{path.relative_to(PACKAGE)} imports ROS: " + "; ".join(found)


@pytest.mark.parametrize("path", [p for p in _modules() if _layer(p) == "ros"],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_every_ros_module_is_ros_wiring(path):
    """Plain Python belongs below (a ROS-free program importing it would need rclpy)."""
    found = _ros_imports(ast.parse(path.read_text(), str(path)))
    assert found or path.name in ROS_WITHOUT_RCLPY, (
        f"ros/{path.name} imports no ROS package: move it to the layer its imports fit (data, io)")
    assert not (found and path.name in ROS_WITHOUT_RCLPY), f"ros/{path.name}: drop it from ROS_WITHOUT_RCLPY"


def test_the_ros_rule_sees_plain_python():
    """The rule itself: a plain module is found, lazy and top-level ROS imports both count."""
    assert _ros_imports(ast.parse("import numpy as np\nfrom axbycz_calib.core.lie import pose_from_pq\n")) == []
    assert _ros_imports(ast.parse("def f():\n    from rclpy.qos import QoSProfile\n")) == ["line 2: rclpy.qos"]
    assert _ros_imports(ast.parse("from tf2_msgs.msg import TFMessage\n")) == ["line 1: tf2_msgs.msg"]


_ISSUE_REF = re.compile(r"\b[Ii]ssues? \d+")


def test_the_package_says_what_it_owns_not_which_issue_brought_it():
    """Docstrings and comments describe the code; the tracker holds its history."""
    found = [f"{p.relative_to(PACKAGE.parent)}:{n}" for p in sorted(PACKAGE.rglob("*.py"))
             for n, line in enumerate(p.read_text().splitlines(), 1) if _ISSUE_REF.search(line)]
    assert not found, found
    assert _ISSUE_REF.search("(issue 12)") and not _ISSUE_REF.search("tissue 3D")


def test_offline_command_does_not_load_scipy_spatial_or_special():
    """scipy.spatial costs about 0.5 s of start-up, scipy.special about 0.3 s: quaternions,
    matrices and rpy are numpy in core.lie and io.result, the chi-square levels come from
    core.chi2's table, so loading the offline command (and the data path) leaves both out."""
    import subprocess
    import sys

    code = ("import sys, axbycz_calib.apps.offline, axbycz_calib.data.pipeline, axbycz_calib.io.result; "
            "print(sorted(m for m in sys.modules if m.startswith(('scipy.spatial', 'scipy.special'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=PACKAGE.parent).stdout.strip()
    assert out == "[]"
