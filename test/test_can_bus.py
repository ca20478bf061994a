"""Bus supervision: error frames, bus-off, link down/up, reconnect with back-off."""

from __future__ import annotations

import uuid

import can
import pytest

from valve_emulators.can import bus as busmod
from valve_emulators.can.bridge import CanBridge
from valve_emulators.can.mapping import load


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def error_frame(cls: int, data1: int = 0) -> can.Message:
    return can.Message(arbitration_id=cls, is_error_frame=True, data=bytes([0, data1, 0, 0, 0, 0, 0, 0]))


def test_error_frames_map_to_controller_states():
    assert busmod.classify_error_frame(error_frame(busmod.CAN_ERR_BUSOFF))[1] == busmod.BUS_OFF
    assert busmod.classify_error_frame(
        error_frame(busmod.CAN_ERR_CRTL, busmod.CAN_ERR_CRTL_TX_PASSIVE))[1] == busmod.ERROR_PASSIVE
    assert busmod.classify_error_frame(
        error_frame(busmod.CAN_ERR_CRTL, busmod.CAN_ERR_CRTL_RX_WARNING))[1] == busmod.ERROR_WARNING
    assert busmod.classify_error_frame(error_frame(busmod.CAN_ERR_RESTARTED))[1] == busmod.ACTIVE
    names, state = busmod.classify_error_frame(error_frame(busmod.CAN_ERR_PROT | busmod.CAN_ERR_ACK))
    assert names == ["protocol", "no_ack"] and state is None
    names, _ = busmod.classify_error_frame(error_frame(busmod.CAN_ERR_CRTL, busmod.CAN_ERR_CRTL_RX_OVERFLOW))
    assert "rx_overflow" in names


class FakeBus:
    def __init__(self) -> None:
        self.closed = False

    def shutdown(self) -> None:
        self.closed = True


class Factory:
    def __init__(self, failures: int) -> None:
        self.failures = failures
        self.calls = 0
        self.buses: list[FakeBus] = []

    def __call__(self) -> FakeBus:
        self.calls += 1
        if self.failures > 0:
            self.failures -= 1
            raise OSError(19, "No such device")
        bus = FakeBus()
        self.buses.append(bus)
        return bus


def make_supervisor(factory, probe=None):
    clock = Clock()
    events = []
    sup = busmod.BusSupervisor(factory, on_up=lambda b: events.append(("up", b)), on_down=lambda: events.append("down"),
                               link_probe=probe, clock=clock, backoff_initial_s=0.1, backoff_max_s=1.0)
    return sup, clock, events


def test_failed_opens_back_off_exponentially_up_to_the_cap():
    factory = Factory(failures=6)
    sup, clock, events = make_supervisor(factory)
    attempts = []
    while factory.calls < 7:
        before = factory.calls
        sup.poll()
        if factory.calls > before:
            attempts.append(round(clock.t, 3))
        clock.t += 0.01
    gaps = [round(b - a, 2) for a, b in zip(attempts, attempts[1:])]
    assert gaps == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.0, 1.0], abs=0.011)  # polled every 10 ms
    assert sup.state == busmod.ACTIVE and sup.connected and events[-1][0] == "up"
    assert sup.failed_attempts == 6 and "No such device" in sup.last_error


def test_a_fault_closes_the_bus_and_the_next_open_is_a_reconnect():
    factory = Factory(failures=0)
    sup, clock, events = make_supervisor(factory)
    sup.poll()
    assert sup.state == busmod.ACTIVE
    sup.report_fault(can.CanOperationError("Failed to transmit: Network is down", 100))
    sup.poll()
    assert sup.state == busmod.DOWN and factory.buses[0].closed and events[-1] == "down"
    assert "Network is down" in sup.last_error
    clock.t += 0.05
    sup.poll()
    assert not sup.connected  # still backing off
    clock.t += 0.06
    sup.poll()
    assert sup.state == busmod.ACTIVE and sup.reconnects == 1 and len(factory.buses) == 2


def test_link_probe_keeps_the_bus_closed_while_the_interface_is_down():
    link = {"up": True}
    factory = Factory(failures=0)
    sup, clock, events = make_supervisor(factory, probe=lambda: link["up"])
    sup.poll()
    link["up"] = False
    sup.poll()
    assert sup.state == busmod.DOWN and sup.last_error == "link down"
    for _ in range(100):
        clock.t += 0.1
        sup.poll()
    assert factory.calls == 1, "no open attempts while the link is down"
    link["up"] = True
    sup.poll()
    assert sup.state == busmod.ACTIVE and sup.reconnects == 1


def test_bus_off_and_recovery_come_from_error_frames():
    sup, clock, events = make_supervisor(Factory(failures=0))
    sup.poll()
    sup.on_error_frame(error_frame(busmod.CAN_ERR_CRTL, busmod.CAN_ERR_CRTL_TX_PASSIVE))
    assert sup.poll() == busmod.ERROR_PASSIVE
    sup.on_error_frame(error_frame(busmod.CAN_ERR_BUSOFF))
    assert sup.poll() == busmod.BUS_OFF
    sup.on_error_frame(error_frame(busmod.CAN_ERR_RESTARTED))
    assert sup.poll() == busmod.ACTIVE
    assert sup.summary()["error_frames"] == {"controller": 1, "bus_off": 1, "restarted": 1}


def test_sysfs_probe_reads_the_interface_flags(tmp_path):
    (tmp_path / "vcan9").mkdir()
    (tmp_path / "vcan9" / "flags").write_text("0xc1\n")
    probe = busmod.sysfs_link_probe("vcan9", root=str(tmp_path))
    assert probe() is True
    (tmp_path / "vcan9" / "flags").write_text("0xc0\n")
    assert probe() is False
    assert busmod.sysfs_link_probe("vcan8", root=str(tmp_path))() is False  # no such interface
    assert busmod.sysfs_link_probe("vcan8", root=str(tmp_path / "nowhere"))() is None


class Link:
    def publish_command(self, instance, values, t_recv_ns=None) -> None:
        pass


def test_the_bridge_keeps_running_through_an_interface_that_fails_and_comes_back():
    channel = f"test-{uuid.uuid4().hex[:8]}"
    state = {"fail": 0, "opens": 0}

    def open_bus():
        state["opens"] += 1
        if state["fail"]:
            state["fail"] -= 1
            raise can.CanInterfaceNotImplementedError("adapter unplugged")
        return busmod.open_python_can_bus("virtual", channel)

    clock = Clock()
    bridge = CanBridge(load(), Link(), interface="virtual", channel=channel, open_bus=open_bus, clock=clock,
                       backoff_initial_s=0.1)
    try:
        bridge.supervise()
        assert bridge.supervisor.state == busmod.ACTIVE
        bridge.supervisor.report_fault(OSError(100, "Network is down"))
        state["fail"] = 2
        for _ in range(80):
            clock.t += 0.01
            bridge.supervise()
        assert bridge.supervisor.state == busmod.ACTIVE
        assert bridge.supervisor.reconnects == 1 and state["opens"] == 4
        diag = bridge.diagnostics()[0]
        assert diag.values["bus_state"] == "active" and diag.values["reconnects"] == "1"
        # every status task exists again after the reconnect
        assert all(st.task is not None for inst in bridge.instances for st in inst.statuses)
    finally:
        bridge.stop()


@pytest.mark.parametrize("state, level", [(busmod.ERROR_PASSIVE, 1), (busmod.BUS_OFF, 2)])
def test_bus_state_sets_the_diagnostics_level(state, level):
    channel = f"test-{uuid.uuid4().hex[:8]}"
    bridge = CanBridge(load(), Link(), interface="virtual", channel=channel, clock=Clock())
    try:
        bridge.supervise()
        cls, data1 = ((busmod.CAN_ERR_CRTL, busmod.CAN_ERR_CRTL_RX_PASSIVE) if state == busmod.ERROR_PASSIVE
                      else (busmod.CAN_ERR_BUSOFF, 0))
        bridge.on_message(error_frame(cls, data1))
        bridge.supervise()
        diag = bridge.diagnostics()[0]
        assert diag.values["bus_state"] == state and diag.level == level
        if state == busmod.BUS_OFF:
            assert "restart" in diag.message
    finally:
        bridge.stop()
