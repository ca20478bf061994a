"""A fifth valve from outside the package: registered through the entry-point group only.

``examples/toy_valve`` is a package of its own (its ``pyproject.toml`` declares
``[project.entry-points."valve_emulators.valves"]``). Each test runs it in a
fresh interpreter that finds it the way an installed distribution is found:
a ``*.dist-info`` with that entry point on ``PYTHONPATH`` (what ``pip install``
writes), no registration call, nothing of it inside ``valve_emulators``. It
goes through ``simulate``, the gap tool and a ROS node, and its numbers are
checked against the valve's own physics (the static force balance), not
against a recording of the tool.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tomllib

from valve_emulators.simulate import read_csv

pytestmark = pytest.mark.slow  # fresh interpreters (numba compiles the toy's kernels once per cache)

ROOT = Path(__file__).resolve().parent.parent
TOY = ROOT / "examples" / "toy_valve"
ATM = 101325.0
SUPPLY = 5.0e6 + ATM


def static_gauge_pressure(current: float, spool_position: float) -> float:
    """The spool's force balance at rest (examples/toy_valve/toy_valve/model.py, shipped values)."""
    force_gain, preload, spring_rate, area = 40.0, 2.0, 2.0e4, 2.0e-5
    return (force_gain * current - preload - spring_rate * spool_position) / area


@pytest.fixture(scope="module")
def toy_env(tmp_path_factory) -> dict[str, str]:
    """os.environ plus a PYTHONPATH holding the toy package and a dist-info with its pyproject's entry points."""
    site = tmp_path_factory.mktemp("site")
    project = tomllib.loads((TOY / "pyproject.toml").read_text())["project"]
    dist = site / f"toy_valve-{project['version']}.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    lines = []
    for group, entries in project["entry-points"].items():
        lines.append(f"[{group}]")
        lines += [f"{name} = {target}" for name, target in entries.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TOY), str(site)] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def cli(env: dict[str, str], *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "valve_emulators", *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def read_simulated(path: Path) -> dict[str, np.ndarray]:
    """``simulate``'s output CSV as columns by name (the time among them)."""
    trace = read_csv(path)
    return {"time": trace.time, **trace.columns}


def test_the_registry_finds_it_after_the_shipped_valves(toy_env, tmp_path):
    probe = ("from valve_emulators import valves; from valve_emulators.models import create; "
             "print(valves.names()); m = create('toy_valve'); print(m.title); print(m.node_rate_hz)")
    out = subprocess.run([sys.executable, "-c", probe], env=toy_env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    names, title, rate = out.stdout.splitlines()
    assert names == str(["brake_valve", "servo_valve", "ehpv", "epva", "toy_valve"])
    assert "pressure-reducing" in title and float(rate) == 1000.0  # its own YAML, from its own package
    # without a validation module the command says so (exit 2), it does not trace back
    done = cli(toy_env, "validate", "toy_valve", cwd=tmp_path)
    assert done.returncode == 2 and "toy_valve has no validation module" in done.stderr, done.stderr


def test_simulate_settles_at_the_spool_force_balance(toy_env, tmp_path):
    (tmp_path / "in.csv").write_text("time,solenoid_current,supply_pressure\n"
                                     f"0,0,{SUPPLY}\n0.5,0.5,{SUPPLY}\n3.0,1.0,{SUPPLY}\n5.5,1.0,{SUPPLY}\n")
    done = cli(toy_env, "simulate", "toy_valve", "--inputs", "in.csv", "--out", "out.csv", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    out = read_simulated(tmp_path / "out.csv")
    t, p, x = out["time"], out["outlet_pressure"], out["spool_position"]
    assert abs(p[t < 0.4] - ATM).max() < 1.0  # closed at 0 A: the preload holds the spool on its seat
    for current, when in ((0.5, 2.9), (1.0, 5.4)):
        k = int(np.argmin(abs(t - when)))
        expected = static_gauge_pressure(current, x[k])
        assert abs((p[k] - ATM) - expected) < 1e-3 * expected, (current, p[k] - ATM, expected)
        assert 0.0 < x[k] < 1.0e-3  # regulating: the spool open inside its stroke
    # the load takes what the metering edge passes once settled
    k = int(np.argmin(abs(t - 5.4)))
    assert out["inlet_flow"][k] == pytest.approx(out["load_flow"][k], rel=1e-3)


def test_the_gap_tool_names_a_sensor_offset_on_it(toy_env, tmp_path):
    rng = np.random.default_rng(7)
    times, currents = [0.0], [0.0]
    while times[-1] < 24.0:
        times.append(round(times[-1] + rng.uniform(0.4, 1.0), 3))
        currents.append(round(rng.uniform(0.1, 1.5), 3))
    (tmp_path / "cmd.csv").write_text("time,solenoid_current,supply_pressure\n" + "".join(
        f"{t},{i},{SUPPLY}\n" for t, i in zip(times, currents)))
    done = cli(toy_env, "simulate", "toy_valve", "--inputs", "cmd.csv", "--out", "truth.csv", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    truth = read_simulated(tmp_path / "truth.csv")
    t = truth["time"]
    held = np.maximum(np.searchsorted(np.array(times), t + 1e-12, side="right") - 1, 0)
    offset = 0.3e5  # a pressure sensor reading 0.3 bar high, 2 kPa of noise
    measured = truth["outlet_pressure"] + offset + rng.normal(0.0, 2.0e3, len(t))
    rows = "".join(f"{float(t[k])!r},{currents[held[k]]},{SUPPLY},{float(measured[k])!r}\n" for k in range(len(t)))
    (tmp_path / "train.csv").write_text("time,solenoid_current,supply_pressure,outlet_pressure\n" + rows)
    done = cli(toy_env, "gap", "toy_valve", "train.csv", "--json", "gap.json", "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    verdict = json.loads((tmp_path / "gap.json").read_text())["verdict"]
    assert verdict["status"] == "explained" and verdict["effect"] == "sensor_offset", verdict
    assert verdict["signal"] == "outlet_pressure"
    assert verdict["params"]["offset"] == pytest.approx(offset, rel=0.1)


@pytest.mark.ros
def test_its_node_runs_from_the_generic_node_module(toy_env, tmp_path, monkeypatch):
    pytest.importorskip("rclpy")
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float64

    from valve_emulators.rig.supervisor import executable
    from valve_emulators.testing import NodeProcess, Probe

    monkeypatch.setenv("PYTHONPATH", toy_env["PYTHONPATH"])  # the node process finds the toy, this one need not
    # no console script for it here: the generic node module with the valve's name (what a rig file starts)
    assert executable("toy_valve_node")[-3:] == ["-m", "valve_emulators.nodes.valve_node", "toy_valve"]
    node = NodeProcess("toy_valve_node", "--ros-args", "-r", "__ns:=/toy", log=tmp_path / "toy_valve_node.log")
    probe = Probe("toy_probe")
    try:
        probe.subscribe(FluidPressure, "/toy/outlet_pressure")
        probe.subscribe(Float64, "/toy/spool_position")
        current = probe.publisher(Float64, "/toy/solenoid_current")
        assert probe.wait_matched([current], ["/toy/outlet_pressure"], timeout=60), node.output()
        end = time.monotonic() + 60.0
        settled = False
        while time.monotonic() < end and not settled:
            current.publish(Float64(data=0.5))
            time.sleep(0.02)
            p, x = probe.latest("/toy/outlet_pressure"), probe.latest("/toy/spool_position")
            if p is not None and x is not None:
                expected = static_gauge_pressure(0.5, x.data)
                settled = abs((p.fluid_pressure - ATM) - expected) < 2e-3 * expected
        assert settled, (probe.latest("/toy/outlet_pressure"), node.output())
    finally:
        probe.close()
        rc = node.stop(signal.SIGINT)
    assert rc == 0, node.output()
