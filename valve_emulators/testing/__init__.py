"""``valve_emulators.testing``: a pytest plugin for integration tests against emulated valves.

Installed with the package (entry point group ``pytest11``), so its fixtures
are there in any pytest run of that environment; from a source checkout,
``pytest -p valve_emulators.testing``. A test::

    import pytest

    @pytest.mark.valve("brake_valve", namespace="/fbv", parameters={"physics.D4": 0.07})
    def test_step(valve):                       # started once per module, reset to rest per test
        valve.set(pedal_travel=0.005)           # stamped commands, kept alive against the watchdog
        valve.wait_until("delivery_pressure", ">", 3.0e5, timeout=2.0)
        valve.ramp("pedal_travel", 0.0, duration=0.5)
        valve.play("recorded_inputs.csv")       # simulate's input CSV, in real time
        valve.compare_with_simulation().assert_close(rtol=0.01)
        valve.recording.to_csv("seen.csv")

Fixtures:

``ros_domain`` (session)
    The ROS domain every node and probe of the run uses, discovery on
    localhost only (``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE``,
    ``ROS_LOCALHOST_ONLY`` set for this process and the nodes it starts, and
    restored afterwards). ``--ros-domain-id N`` (or ini ``ros_domain_id``)
    chooses it: a number, ``env`` (keep ``ROS_DOMAIN_ID`` as set) or ``auto``
    (default: 1 + pid % 100, never the default domain 0).
``valve_factory`` (module)
    ``valve_factory(valve, namespace="/", parameters=None, *, params_file=None,
    in_process=False)`` -> :class:`EmulatedValve`, discovered and at rest. The
    same arguments again in the module give the running node, reset
    (``~/reset``) instead of restarted. ``valve_factory.rig(rig_file_or_spec,
    in_process=True)`` -> :class:`EmulatedRig` (the valves by namespace).
    Everything stops at the end of the module.
``valve`` (function)
    The valve of the nearest ``@pytest.mark.valve(...)`` marker (the
    ``valve_factory`` arguments), at rest with a fresh recording.

A failing test that used them gets a ``valve_emulators`` report section: per
valve what was seen and commanded, the node's diagnostics and its log tail.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from .kit import EmulatedRig, EmulatedValve

#: public names and where they live: imported on first use, so that loading the plugin (in every pytest
#: run of an environment with this package) costs no numpy, numba or rclpy import
_LAZY = {
    **{n: "kit" for n in ("Comparison", "EmulatedRig", "EmulatedValve", "Recording", "compare", "instance_model",
                          "start_rig", "start_valve", "valve_instance")},
    **{n: "ros" for n in ("NodeProcess", "Probe", "diagnostics_values", "isolate", "node_command", "restore")},
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ValveFactory", "choose_domain", *_LAZY]

_MARKER = ("valve(name, namespace='/', parameters=None, *, params_file=None, in_process=False): "
           "the valve the valve_emulators `valve` fixture starts (see valve_emulators.testing)")


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("valve_emulators", "valve_emulators integration tests")
    group.addoption("--ros-domain-id", dest="valve_emulators_domain", default=None, metavar="N|env|auto",
                    help="ROS domain of the emulated valves and probes: a number 0-232, env (ROS_DOMAIN_ID as "
                    "set) or auto (1 + pid % 100; the default, or ini ros_domain_id)")
    parser.addini("ros_domain_id", "ROS domain of the valve_emulators fixtures: N, env or auto", default="auto")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", _MARKER)
    choice = config.getoption("valve_emulators_domain") or config.getini("ros_domain_id") or "auto"
    try:
        choose_domain(choice)
    except ValueError as exc:
        raise pytest.UsageError(f"--ros-domain-id / ros_domain_id: {exc}") from None


def choose_domain(choice: str, environ: Mapping[str, str] | None = None, pid: int | None = None) -> int:
    """The domain id for ``choice`` (a number, ``env`` or ``auto``; ValueError otherwise)."""
    environ = os.environ if environ is None else environ
    choice = str(choice).strip().lower()
    if choice == "env" and environ.get("ROS_DOMAIN_ID", "").strip():
        choice = environ["ROS_DOMAIN_ID"].strip()
    elif choice in ("env", "auto", ""):
        return 1 + (os.getpid() if pid is None else pid) % 100
    try:
        domain = int(choice)
    except ValueError:
        raise ValueError(f"ROS domain id must be a number 0-232, env or auto; got {choice!r}") from None
    if not 0 <= domain <= 232:
        raise ValueError(f"ROS domain id must be 0-232, got {domain}")
    return domain


@pytest.fixture(scope="session")
def ros_domain(request: pytest.FixtureRequest) -> Iterator[int]:
    """The isolated ROS domain (see the module docstring)."""
    config = request.config
    domain = choose_domain(config.getoption("valve_emulators_domain") or config.getini("ros_domain_id") or "auto")
    from .ros import isolate, restore

    previous = isolate(domain)
    yield domain
    restore(previous)


class ValveFactory:
    """Starts valves and rigs once per module and hands them out again reset (the ``valve_factory`` fixture)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self._valves: dict[Any, EmulatedValve] = {}
        self._rigs: dict[Any, EmulatedRig] = {}
        self.used: list[EmulatedValve] = []  # in the current test (for the failure report)

    def __call__(self, valve: str, namespace: str = "/", parameters: Mapping[str, Any] | None = None, *,
                 params_file: str | Path | None = None, in_process: bool = False) -> EmulatedValve:
        key = (valve, namespace, repr(sorted((parameters or {}).items())), str(params_file), in_process)
        running = self._valves.get(key)
        if running is not None and (running.process is None or running.process.running()):
            running.reset()
        else:
            if running is not None:
                self._valves.pop(key).close()
            from .kit import start_valve

            running = start_valve(valve, namespace, parameters, params_file=params_file, in_process=in_process,
                                  log_dir=self.log_dir)
            self._valves[key] = running
        self.used.append(running)
        return running

    def rig(self, rig: Any, *, in_process: bool = True) -> EmulatedRig:
        key = (str(rig) if not hasattr(rig, "valves") else id(rig), in_process)
        running = self._rigs.get(key)
        if running is not None:
            running.reset()
        else:
            from .kit import start_rig

            running = start_rig(rig, in_process=in_process, log_dir=self.log_dir)
            self._rigs[key] = running
        self.used.extend(running.values())
        return running

    def close(self) -> None:
        from .kit import close_all

        closers = [v.close for v in self._valves.values()] + [r.close for r in self._rigs.values()]
        self._valves.clear()
        self._rigs.clear()
        close_all(closers)


@pytest.fixture(scope="module")
def valve_factory(ros_domain: int, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ValveFactory]:
    """Start valves (and rigs) for this module (see the module docstring)."""
    factory = ValveFactory(tmp_path_factory.mktemp("valve_emulators"))
    yield factory
    factory.close()


@pytest.fixture
def valve(request: pytest.FixtureRequest, valve_factory: ValveFactory) -> EmulatedValve:
    """The valve of the nearest ``@pytest.mark.valve(...)``, at rest, recording."""
    marker = request.node.get_closest_marker("valve")
    if marker is None:
        pytest.fail("the `valve` fixture needs a marker saying which valve, e.g. "
                    "@pytest.mark.valve('brake_valve', namespace='/fbv')", pytrace=False)
    return valve_factory(*marker.args, **marker.kwargs)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Any:
    report = yield
    factory = getattr(item, "funcargs", {}).get("valve_factory")
    if isinstance(factory, ValveFactory):
        if report.failed and factory.used:
            report.sections.append(("valve_emulators", "\n\n".join(
                v._why(f"{v.node_name} ({v.valve})") for v in dict.fromkeys(factory.used))))
        if report.when == "teardown":
            factory.used = []
    return report
