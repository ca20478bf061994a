"""Test-wide settings: DDS never leaves the machine; numba cache per run."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

# Every test process and every node it starts talks only to loopback, on a
# domain of its own (CI sets one; otherwise derive one from the pid).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_LOCALHOST_ONLY"] = "1"
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "1")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "test"))

# Test tiers (pytest.ini's markers; tools/test --fast runs -m "not slow and not ros and not uml").
# `ros` and `uml` are given here from what a test uses, so a new test is tiered without anyone
# remembering to; `slow` is given by the slow modules themselves (pytestmark) or per test.
# test/test_tiers.py checks the tiers against the tests' sources.
ROS_FIXTURES = frozenset({"ros_domain", "valve_factory", "valve"})  # valve_emulators.testing: they start nodes
UML_MODULES = frozenset({"test_can_socketcan.py"})  # needs vcan (tools/test runs it again in a UML guest)


def _fixture_modules(item):
    """{fixture name: module of its definition} of the fixtures item uses (a parametrized argument has none)."""
    defs = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
    return {name: getattr(d[-1].func, "__module__", "") for name, d in defs.items() if d}


def _uses_kit_fixture(item):
    return any(m.startswith("valve_emulators.testing") for name, m in _fixture_modules(item).items()
               if name in ROS_FIXTURES)


COLLECTED = {"items": None}  # this session's tests before any -m/-k deselection, if it collected the testpaths


def tiers_rows(items):
    """Each test's tier markers and the source of it and of the repository's fixtures it uses (test_tiers.py)."""
    import inspect

    def source(func):
        try:
            if str(ROOT) in (inspect.getsourcefile(func) or ""):
                return inspect.getsource(func)
        except (OSError, TypeError):
            pass
        return ""

    rows = []
    for item in items:
        func = getattr(item, "function", None)
        fixtures = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
        parts = [source(func)] if func else []
        parts += [source(d.func) for defs in fixtures.values() for d in defs]
        rows.append({"nodeid": item.nodeid, "markers": sorted({m.name for m in item.iter_markers()}),
                     "fixtures": sorted(f"{n}@{m}" for n, m in _fixture_modules(item).items()),
                     "source": "\n".join(parts)})
    return rows


@pytest.hookimpl(tryfirst=True)  # before the -m deselection (the mark plugin's hook) looks at them
def pytest_collection_modifyitems(config, items):
    for item in items:
        if _uses_kit_fixture(item):
            item.add_marker(pytest.mark.ros)
        if item.path.name in UML_MODULES:
            item.add_marker(pytest.mark.uml)
            item.add_marker(pytest.mark.ros)  # its rigs are ROS nodes too
    if config.args_source == pytest.Config.ArgsSource.TESTPATHS:  # the whole suite (tools/test, tools/test --fast)
        COLLECTED["items"] = list(items)
    if os.environ.get("VALVE_EMULATORS_TIERS_DUMP"):
        import json

        Path(os.environ["VALVE_EMULATORS_TIERS_DUMP"]).write_text(json.dumps(tiers_rows(items)))
