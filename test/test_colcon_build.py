"""``colcon build`` (pip-installed colcon) puts every node where ``ros2 run`` looks."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a colcon build

ROOT = Path(__file__).resolve().parent.parent
COLCON = Path(sys.executable).parent / "colcon"


def console_scripts() -> list[str]:
    """The names of setup.py's ``console_scripts`` (not its other entry points: pytest11, can.interface)."""
    from test_dependencies import setup_literals

    return [entry.split("=", 1)[0].strip() for entry in setup_literals()["ENTRY_POINTS"]["console_scripts"]]


@pytest.mark.skipif(not COLCON.exists(), reason="colcon-core/colcon-ros not installed (tools/setup installs them)")
def test_colcon_build_installs_every_executable_into_lib_valve_emulators(tmp_path):
    src = tmp_path / "ws" / "src" / "valve_emulators"
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    for rel in files:
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    env = dict(os.environ, PATH=f"{COLCON.parent}:{os.environ['PATH']}")
    out = subprocess.run([str(COLCON), "build"], cwd=tmp_path / "ws",
                         env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    lib = tmp_path / "ws" / "install" / "valve_emulators" / "lib" / "valve_emulators"
    expected = console_scripts()
    assert "brake_valve_node" in expected and "valve-emulators" in expected
    for name in expected:
        assert (lib / name).is_file() and os.access(lib / name, os.X_OK), f"{name} missing from {lib}"
    share = tmp_path / "ws" / "install" / "valve_emulators" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "valve_emulators").exists()
    assert (share / "valve_emulators" / "package.xml").exists()
    assert (share / "valve_emulators" / "config" / "brake_valve.yaml").exists()
    # the installed copy runs from the install space, as `ros2 run` would start it
    site = next((tmp_path / "ws" / "install" / "valve_emulators" / "lib").glob("python3*/site-packages"))
    run = subprocess.run([str(lib / "valve-emulators"), "simulate", "--help"], capture_output=True, text=True,
                         env=dict(env, PYTHONPATH=str(site)), cwd=tmp_path, timeout=120)
    assert run.returncode == 0, run.stderr
