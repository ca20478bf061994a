"""The kit's pytest plugin (valve_emulators.testing) in a fresh pytest run of its own, as a user's suite loads it.

The run is a subprocess: an in-process run (pytester's ``runpytest``) empties and refills ``sys.modules``
around itself, and a valve node or probe thread of this session importing during that window can
fail the run: the likely cause of ``RuntimeError: dictionary keys changed during iteration`` in CI
(stop 28), when this test sat in test_testing_kit.py with that module's in-process rig (11 threads)
still ticking.
"""

from __future__ import annotations

import json
import os

pytest_plugins = ["pytester"]

INNER_TESTS = """
import os

def test_domain(ros_domain):
    assert ros_domain == 77 and os.environ["ROS_DOMAIN_ID"] == "77"
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_LOCALHOST_ONLY" not in os.environ

def test_no_marker(valve):
    pass
"""
#: the ROS environment the plugin sets and must restore
ROS_KEYS = ("ROS_DOMAIN_ID", "ROS_LOCALHOST_ONLY", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")
#: writes it as it is once the session (and its session-scoped ``ros_domain``) has ended
INNER_CONFTEST = f"""
import json
import os
from pathlib import Path

def pytest_unconfigure(config):
    Path("env_after.json").write_text(json.dumps({{k: os.environ.get(k) for k in {ROS_KEYS!r}}}))
"""


def test_the_plugin_isolates_a_domain_restores_it_and_says_when_a_valve_marker_is_missing(pytester):
    pytester.makepyfile(test_user=INNER_TESTS)
    pytester.makeconftest(INNER_CONFTEST)
    # the plugin is the installed pytest11 entry point; -p names it as a user's pytest.ini might
    result = pytester.runpytest_subprocess("-p", "valve_emulators.testing", "--ros-domain-id", "77", timeout=300)
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*the `valve` fixture needs a marker saying which valve*"])
    after = json.loads((pytester.path / "env_after.json").read_text())
    assert after == {k: os.environ.get(k) for k in ROS_KEYS}  # restored to what the run started with
    assert after["ROS_DOMAIN_ID"] != "77"
    result = pytester.runpytest_subprocess("-p", "valve_emulators.testing", "--ros-domain-id", "300", "-k",
                                           "domain", timeout=300)
    assert result.ret != 0
    result.stderr.fnmatch_lines(["*--ros-domain-id / ros_domain_id: ROS domain id must be 0-232, got 300*"])
