"""The valve registry (valve_emulators.valves): the entry-point group, its refusals, register/unregister."""

from __future__ import annotations

import importlib.metadata

import pytest

from valve_emulators import valves
from valve_emulators.models import VALVES, create


@pytest.fixture
def entry_points(monkeypatch):
    """Replace the installed entry points of the group by the given ones (the registry re-read)."""

    def install(*entries: tuple[str, str]) -> None:
        eps = [importlib.metadata.EntryPoint(name, value, valves.GROUP) for name, value in entries]
        monkeypatch.setattr(importlib.metadata, "entry_points",
                            lambda group=None: [e for e in eps if group in (None, e.group)])

    yield install
    monkeypatch.undo()
    valves.refresh()


def test_the_shipped_valves_come_first_in_their_order():
    assert valves.names()[:4] == list(valves.SHIPPED)
    for name in valves.SHIPPED:
        valve = valves.get(name)
        assert valve.model_class().name == name
        assert valve.validation() is not None and valve.gap() is not None and valve.demo_script() is not None
        assert valve.config_path().name == f"{name}.yaml"


def test_setup_py_registers_the_same_valves(tmp_path):
    from test_dependencies import setup_literals

    lit = setup_literals()
    assert lit["VALVES"] == list(valves.SHIPPED)
    assert lit["ENTRY_POINTS"][valves.GROUP] == [f"{v} = valve_emulators.valves.{v}:VALVE" for v in valves.SHIPPED]
    scripts = lit["ENTRY_POINTS"]["console_scripts"]
    assert all(f"{v}_node = valve_emulators.valves.{v}:main" in scripts for v in valves.SHIPPED)


def test_an_unknown_valve_is_refused_with_the_valid_names():
    with pytest.raises(ValueError, match="unknown valve 'no_such_valve'; valid: brake_valve, ehpv, epva, servo_valve"):
        valves.get("no_such_valve")
    assert "no_such_valve" not in VALVES


def test_a_broken_entry_point_warns_and_leaves_the_others(entry_points):
    entry_points(("ghost_valve", "no_such_package_anywhere:VALVE"),
                 ("brake_valve", "valve_emulators.valves.brake_valve:VALVE"))
    with pytest.warns(UserWarning, match="valve 'ghost_valve' .* cannot be loaded"):
        names = valves.refresh()
    assert list(names) == list(valves.SHIPPED)


def test_an_entry_point_that_is_not_a_valve_of_its_name_is_refused(entry_points):
    entry_points(("other_name", "valve_emulators.valves.brake_valve:VALVE"))
    with pytest.warns(UserWarning, match="is not a Valve named 'other_name'"):
        valves.refresh()
    assert "other_name" not in valves.names()


#: a second valve named like a shipped one (what another distribution could register)
IMPOSTOR = valves.Valve("ehpv", "valve_emulators.valves.brake_valve.model:BrakeValve", package=__name__)


def test_a_second_registration_of_a_shipped_name_is_refused(entry_points):
    entry_points(("ehpv", "test_valve_registry:IMPOSTOR"))
    with pytest.warns(UserWarning, match="valve 'ehpv' is registered twice"):
        valves.refresh()
    assert valves.get("ehpv").model.endswith(":EHPV")


def test_register_and_unregister_in_a_running_process():
    shipped = valves.get("brake_valve")
    twin = valves.Valve("brake_twin", shipped.model, package="no_such_package_for_parts",
                        params_file=str(shipped.config_path()))
    valves.register(twin)
    try:
        assert "brake_twin" in VALVES
        assert twin.validation() is None and twin.gap() is None and twin.demo_script() is None  # optional parts
        model = create("brake_twin")
        assert model.parameter_vector().tolist() == create("brake_valve").parameter_vector().tolist()
    finally:
        valves.unregister("brake_twin")
    assert "brake_twin" not in VALVES


def test_the_socketcan_suite_drives_every_shipped_valve():
    """The UML guest's end-to-end test is parametrised from the mapping and the registry: it must not
    lose a valve silently (it once lost all four when their node modules moved)."""
    pytest.importorskip("rclpy")
    pytest.importorskip("can")
    import test_can_socketcan as suite

    from valve_emulators.can.mapping import load

    assert {inst.valve for inst in suite.driven_instances(load())} >= set(valves.SHIPPED)
