"""The test tiers stay honest: what starts ROS is marked `ros`, the fast tier is a real share, nothing is dropped.

The whole suite's tests, as this session collected them before any -m deselection (tools/test,
tools/test --fast) or else as a ``--collect-only`` subprocess does, with their markers and the
source of each and of the repository's fixtures it uses (test/conftest.py tiers_rows); a test whose source
starts a ROS node (rclpy.init, a node process, a valve or rig of the kit, a probe) must carry `ros`,
and one in test/test_can_socketcan.py `uml`. The default run deselects nothing.
"""

from __future__ import annotations

import configparser
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FAST = "not slow and not ros and not uml"
# what starts a ROS node, a ROS process or a DDS participant (in the test, or in a fixture it uses); a
# subprocess `valve-emulators up` starts a rig
STARTS_ROS = re.compile(r"rclpy\.init\(|rclpy\.create_node\(|\bNodeProcess\b|\bstart_valve\(|\bstart_rig\(|\bProbe\("
                        r"|\bnetns\b|\bspin_once\(|\bspin_until|\"ros2\"|valve[-_]emulators\"\)?, \"up\"")


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """(rows, summary): this session's own collection when it is the whole suite, else a subprocess's."""
    import conftest

    if conftest.COLLECTED["items"] is not None:
        items = conftest.COLLECTED["items"]
        return conftest.tiers_rows(items), None
    dump = tmp_path_factory.mktemp("tiers") / "items.json"
    env = dict(os.environ, VALVE_EMULATORS_TIERS_DUMP=str(dump))
    proc = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:randomly"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"collection failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    items = json.loads(dump.read_text())
    summary = proc.stdout.strip().splitlines()[-1]
    return items, summary


def test_every_test_that_starts_ros_is_marked_ros(collected):
    items, _ = collected
    unmarked = [i["nodeid"] for i in items if STARTS_ROS.search(i["source"]) and "ros" not in i["markers"]]
    assert not unmarked, ("these tests (or fixtures they use) start ROS but are not marked `ros` (add "
                          "pytestmark = pytest.mark.ros, or a fixture in test/conftest.py ROS_FIXTURES):\n  "
                          + "\n  ".join(unmarked))


def test_the_kit_fixtures_and_the_socketcan_tests_are_tiered(collected):
    items, _ = collected
    kit_fixtures = {f"{name}@valve_emulators.testing" for name in ("valve", "valve_factory", "ros_domain")}
    kit = [i["nodeid"] for i in items if kit_fixtures & set(i["fixtures"]) and "ros" not in i["markers"]]
    assert not kit, "tests using the kit's ROS fixtures without the `ros` marker:\n  " + "\n  ".join(kit)
    socketcan = [i for i in items if i["nodeid"].startswith("test/test_can_socketcan.py::")]
    assert socketcan, "test/test_can_socketcan.py was collected"
    assert all("uml" in i["markers"] for i in socketcan), "every SocketCAN test is marked `uml`"
    assert all(i["nodeid"].startswith("test/test_can_socketcan.py::") for i in items if "uml" in i["markers"])


def test_the_fast_tier_is_a_real_share_of_the_suite(collected):
    items, _ = collected
    fast = [i for i in items if not {"slow", "ros", "uml"} & set(i["markers"])]
    assert len(fast) > 300, f"the fast tier ({FAST}) selects only {len(fast)} of {len(items)} tests"
    assert len(fast) < len(items), "the fast tier leaves something out"


def test_the_default_run_deselects_nothing(collected):
    items, summary = collected
    assert summary is None or re.fullmatch(rf"{len(items)} tests? collected in .*", summary), \
        f"the default collection ({summary!r}) is every test ({len(items)}): nothing deselected"
    ini = configparser.ConfigParser()
    ini.read(ROOT / "pytest.ini")
    addopts = ini.get("pytest", "addopts", fallback="").split()
    assert not {"-m", "-k", "--deselect", "--ignore"} & set(addopts), \
        f"pytest.ini addopts must not deselect tests (tools/test --fast does): {addopts}"
