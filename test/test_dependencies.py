"""Every import of the package is declared: setup.py (pip) and package.xml (rosdep), and the entry points
import with the declared requirements alone."""

from __future__ import annotations

import ast
import importlib.metadata as md
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "valve_emulators"

#: import name -> rosdep key in package.xml (the ROS packages and the python3-* system keys)
ROSDEP_KEYS = {
    "rclpy": "rclpy", "rcl_interfaces": "rcl_interfaces", "builtin_interfaces": "builtin_interfaces",
    "ament_index_python": "ament_index_python", "std_msgs": "std_msgs", "sensor_msgs": "sensor_msgs",
    "diagnostic_msgs": "diagnostic_msgs", "std_srvs": "std_srvs", "launch": "launch", "launch_ros": "launch_ros",
    "numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml", "numba": "python3-numba",
    "matplotlib": "python3-matplotlib", "can": "python3-can", "cantools": "python3-cantools",
    "rosbags": "python3-rosbags-pip", "crccheck": "python3-crccheck-pip",
    "orjson": "python3-orjson",
}
#: the plugin's own runtime: pytest is the test runner that loads it
TEST_ONLY = {"pytest"}
#: modules a dependency imports only if they happen to be installed (not ours to declare)
OPTIONAL_OF_DEPENDENCIES = {"coverage": "numba.misc.coverage_support"}


def setup_literals() -> dict:
    """The upper-case assignments of setup.py (INSTALL_REQUIRES, EXTRAS_REQUIRE, ENTRY_POINTS, ...), evaluated
    from literals and each other without running setup()."""
    values: dict = {}
    for node in ast.parse((ROOT / "setup.py").read_text()).body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name) \
                and node.targets[0].id.isupper():
            code = compile(ast.Expression(node.value), "setup.py", "eval")
            values[node.targets[0].id] = eval(code, {"__builtins__": {}}, dict(values))  # noqa: S307
    return values


def _name(req: str) -> str:
    return Requirement(req).name.lower().replace("_", "-")


def closure(requirements: list[str]) -> set[str]:
    """The distributions ``requirements`` bring (transitively, as installed here; no extras of theirs)."""
    seen: set[str] = set()
    todo = [_name(r) for r in requirements]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        try:
            reqs = md.requires(name) or []
        except md.PackageNotFoundError:
            continue
        for r in reqs:
            req = Requirement(r)
            if req.marker is None or req.marker.evaluate({"extra": ""}):
                todo.append(req.name.lower().replace("_", "-"))
    return seen


def distributions_of(module: str) -> set[str]:
    return {d.lower().replace("_", "-") for d in md.packages_distributions().get(module, [])}


def third_party_imports() -> dict[str, set[str]]:
    """Top-level names of every import in valve_emulators/ (module level and inside functions) -> files."""
    stdlib = set(sys.stdlib_module_names)
    found: dict[str, set[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                if top not in stdlib and top != "valve_emulators":
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


@pytest.mark.slow
def test_every_third_party_import_is_a_declared_requirement_and_a_rosdep_key():
    lit = setup_literals()
    declared = closure(lit["INSTALL_REQUIRES"] + [r for reqs in lit["EXTRAS_REQUIRE"].values() for r in reqs])
    package_xml = (ROOT / "package.xml").read_text()
    keys = set(re.findall(r"<(?:exec_|test_)?depend>([\w-]+)</", package_xml))
    imports = third_party_imports()
    assert {"numpy", "rclpy", "cantools", "can", "rosbags", "std_srvs", "pytest"} <= set(imports)
    undeclared = {m: files for m, files in imports.items()
                  if not distributions_of(m) or not distributions_of(m) & declared}
    assert not undeclared, f"imported but not brought by setup.py's requirements: {undeclared}"
    missing_keys = {m: ROSDEP_KEYS.get(m) for m in imports if m not in TEST_ONLY and ROSDEP_KEYS.get(m) not in keys}
    assert not missing_keys, f"imported but no rosdep key in package.xml: {missing_keys}"
    # the launch file (outside the package) too
    assert {"launch", "launch_ros"} <= keys
    assert "<test_depend>can-utils</test_depend>" in package_xml and "<test_depend>python3-pytest" in package_xml
    # and nothing declared that nothing imports (mcap: rosbags writes MCAP itself)
    assert not any(_name(r) == "mcap" for r in lit["INSTALL_REQUIRES"])
    assert "mcap" not in (ROOT / "requirements.txt").read_text()


def test_the_license_file_is_the_license_package_xml_names():
    assert "<license>Apache-2.0</license>" in (ROOT / "package.xml").read_text()
    text = (ROOT / "LICENSE").read_text()
    assert "Apache License" in text and "Version 2.0, January 2004" in text and "END OF TERMS AND CONDITIONS" in text


_PROBE = r"""
import importlib, json, sys
before = set(sys.modules)
out = {}
for target in json.loads(sys.argv[1]):
    module, _, attr = target.partition(":")
    mod = importlib.import_module(module)
    if attr:
        assert getattr(mod, attr, None) is not None, target
out = sorted({m.split(".")[0] for m in sys.modules} - {m.split(".")[0] for m in before})
print(json.dumps(out))
"""


@pytest.mark.slow
@pytest.mark.parametrize("group, extras", [("console_scripts", ["ros"]), ("pytest11", ["test"]), ("can.interface", []),
                                         ("valve_emulators.valves", [])])
def test_every_entry_point_imports_with_what_it_declares(group, extras):
    """Each entry point's module in a fresh interpreter; everything it pulls in is declared for it."""
    lit = setup_literals()
    targets = [e.split("=", 1)[1].strip() for e in lit["ENTRY_POINTS"][group]]
    assert targets, group
    allowed = closure(lit["INSTALL_REQUIRES"] + [r for x in extras for r in lit["EXTRAS_REQUIRE"][x]])
    out = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(targets)], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    stdlib = set(sys.stdlib_module_names) | {"valve_emulators", "__main__", "_distutils_hack", "sitecustomize"}
    loaded = [m for m in json.loads(out.stdout.strip().splitlines()[-1])
              if m not in stdlib and m not in OPTIONAL_OF_DEPENDENCIES and not m.startswith("_")]
    unowned = {m: sorted(distributions_of(m)) for m in loaded
               if distributions_of(m) and not distributions_of(m) & allowed}
    assert not unowned, f"{group} imports modules of undeclared distributions: {unowned}"
