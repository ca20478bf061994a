"""The ECU side: `valve-emulators ecu`, the API the demo uses, the bench registration."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from valve_emulators.can.bench import model_response_ticks
from valve_emulators.can.ecu import EcuEmulator, choose_bus, command_defaults, step_profile, vcan_available
from valve_emulators.can.mapping import load
from valve_emulators.cli import SUBCOMMANDS, build_parser
from valve_emulators.cli.bench import EXTRA_BENCHES
from valve_emulators.models import VALVES, model_class


def test_ecu_and_bench_can_are_registered():
    assert "ecu" in SUBCOMMANDS
    assert EXTRA_BENCHES["can"] == "valve_emulators.can.bench:main"
    args = build_parser().parse_args(["ecu", "brake_valve", "--local", "--profile", "sine"])
    assert args.valve == "brake_valve" and args.local and args.profile == "sine"


def test_choose_bus_says_what_it_chose():
    interface, channel, why = choose_bus("vcan0")
    if vcan_available("vcan0"):
        assert (interface, channel) == ("socketcan", "vcan0")
    else:  # this host carries udp_loopback (test_can_udp.py), so auto takes it, on the channel asked for
        assert (interface, channel) == ("udp_loopback", "vcan0") and "no SocketCAN vcan0" in why
        assert "modprobe vcan" in why


@pytest.mark.slow
def test_ecu_cli_drives_a_local_brake_valve_and_prints_its_status():
    proc = subprocess.run([sys.executable, "-m", "valve_emulators", "ecu", "brake_valve", "--local",
                           "--interface", "virtual", "--channel", "ecu-cli-test", "--value", "0.00508",
                           "--duration", "2.5", "--print-rate", "2"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if "delivery_pressure=" in ln]
    assert lines, proc.stdout
    final = float(lines[-1].split("delivery_pressure=")[1].split()[0])
    assert final > 101325.0 + 15.0 * 6894.76, proc.stdout  # applied (offline it laps at 26.7 psig)
    assert "received" in proc.stdout and "E2E errors" not in proc.stdout


def test_ecu_cli_refuses_unknown_signals_with_the_valid_ones():
    proc = subprocess.run([sys.executable, "-m", "valve_emulators", "ecu", "brake_valve", "--local",
                           "--interface", "virtual", "--signal", "pedal_force"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "pedal_travel" in proc.stderr


@pytest.mark.parametrize("valve", sorted(VALVES))
def test_command_defaults_are_the_models_input_defaults_within_the_frame(valve):
    inst = next(i for i in load().instances if i.valve == valve)
    defaults = command_defaults(inst)
    for sig in model_class(valve).inputs:
        spec = next(s for s in inst.command.signals if s.topic == sig.name)
        assert defaults[sig.name] == spec.clip(sig.default)


def test_step_profile_steps_the_first_signal_to_30_percent_of_its_range():
    inst = load().instance("/brake_valve")
    profile = step_profile(inst, at=1.0)
    assert profile(0.5)["/brake_valve"] == {"pedal_travel": 0.0}
    assert profile(1.5)["/brake_valve"]["pedal_travel"] == pytest.approx(0.0045)


def test_ecu_frames_carry_an_incrementing_counter_and_a_valid_crc():
    import can

    bus = can.Bus(interface="virtual", channel="ecu-frames-test")
    try:
        ecu = EcuEmulator(bus, namespaces=["/brake_valve"])
        inst = ecu.config.instance("/brake_valve")
        frames = [ecu.frame("/brake_valve") for _ in range(20)]
        ecu.close()
    finally:
        bus.shutdown()
    prof = inst.command.profile
    assert [prof.counter_of(f.data) for f in frames] == [k % 16 for k in range(20)]
    assert all(prof.check_crc(f.data) for f in frames)
    assert all(f.arbitration_id == 0x180 and not f.is_extended_id for f in frames)


def test_the_ecu_sends_from_a_real_time_thread_where_asked_and_a_rig_asks_below_its_valves():
    import time
    from pathlib import Path

    import can

    from valve_emulators.rig.config import load_rig
    from valve_emulators.rig.session import RigSession

    bus = can.Bus(interface="virtual", channel="ecu-priority-test")
    valve = can.Bus(interface="virtual", channel="ecu-priority-test")
    try:
        ecu = EcuEmulator(bus, namespaces=["/brake_valve"], realtime_priority=7)
        ecu.start()
        status = ecu.config.instance("/brake_valve").statuses[0]
        valve.send(can.Message(arbitration_id=status.frame_id, is_extended_id=status.is_extended,
                               data=bytes(status.message.length)))
        deadline = time.monotonic() + 5.0
        while not (ecu.scheduling and ecu.receive_scheduling) and time.monotonic() < deadline:
            time.sleep(0.01)
        ecu.close()
    finally:
        bus.shutdown()
        valve.shutdown()
    for got in (ecu.scheduling, ecu.receive_scheduling):  # the sending thread, the receiving thread
        assert got == "SCHED_FIFO 7" or got.startswith("SCHED_OTHER (SCHED_FIFO 7 refused"), got
    rig = load_rig("rig_default.yaml")  # valve nodes at 50, their feeders at 49 and 48
    assert RigSession(rig, Path("unused")).ecu_priority() == 45
    rig.valves[0].settings["realtime_priority"] = 0
    assert RigSession(rig, Path("unused")).ecu_priority() == 0


def test_a_driven_ecu_never_evaluates_a_script_before_its_start():
    import time

    import can

    bus = can.Bus(interface="virtual", channel="ecu-script-start-test")
    seen: list[float] = []
    try:
        ecu = EcuEmulator(bus, namespaces=["/servo_valve"])
        ecu.start()  # its thread reads the clock, then drive() sets t0 after that read
        for _ in range(20):
            ecu.drive({"/servo_valve": lambda t: seen.append(t) or {}}, time.monotonic() + 0.003)
            time.sleep(0.004)
        ecu.close()
    finally:
        bus.shutdown()
    assert seen and min(seen) >= 0.0


def test_a_recording_ecu_on_udp_loopback_records_each_command_at_the_instant_its_valve_stamps_it():
    """What ``demo --check`` places the commands at: the stamp the valve's endpoint gets, not the send call's."""
    import time

    from valve_emulators.can.udp import LoopbackUdpBus

    channel = f"ecu_stamps_{time.time_ns() % 10**9}"
    config = load()
    inst = config.instance("/epva")  # an extended ID
    tx = LoopbackUdpBus(channel)
    valve = LoopbackUdpBus(channel, can_filters=[{"can_id": inst.command.frame_id, "can_mask": 0x1FFFFFFF,
                                                  "extended": inst.command.is_extended}])
    try:
        ecu = EcuEmulator(tx, config, namespaces=[inst.namespace], record=True)
        for _ in range(10):
            ecu.send_once(inst.namespace)
        recorded = list(ecu.sent_log[inst.namespace])
        ecu.close()
        got = [valve.recv(1.0) for _ in recorded]
    finally:
        tx.shutdown()
        valve.shutdown()
    assert [bytes(m.data) for m in got] == [data for _, data in recorded]
    assert [m.timestamp for m in got] == pytest.approx([t for t, _ in recorded], abs=1e-6)


@pytest.mark.parametrize("valve", sorted(VALVES))
def test_the_bench_step_of_every_valve_is_visible_in_its_status(valve):
    """The bench measures latency to the first changed status frame and subtracts the model's own
    response to the step (offline): the step must change the status for good, and soon against the
    status cycle (the EPVA's solenoid needs ~3 ms to move the valve; the others respond in a tick)."""
    inst = next(i for i in load().instances if i.valve == valve)
    spec = inst.bench
    for low, high in ((spec["low"], spec["high"]), (spec["high"], spec["low"])):
        ticks = model_response_ticks(inst, spec["input"], float(low), float(high), 1000.0)
        assert ticks is not None and ticks <= 10, f"{valve}: the status changes only {ticks} ticks after the step"


def test_the_models_own_response_is_taken_step_by_step_from_the_recorded_commands():
    """`bench can` subtracts, per step, when the model itself changes the status after that command
    (offline, from the commands as sent): from rest a brake-valve pedal step shows within a tick, as
    `model_response_ticks` says; a 1 um step (one DBC count) after it changes nothing the status frame
    carries, which the bench reports as unknown instead of counting its wait as rig latency."""
    from valve_emulators.can.fidelity import model_responses
    from valve_emulators.can.frames import FrameEncoder
    from valve_emulators.models import create

    inst = next(i for i in load().instances if i.valve == "brake_valve")
    model = create("brake_valve")
    enc = FrameEncoder(inst.command, command_defaults(inst))
    sent, t_step = [], 1.0 + 0.37e-3
    for k in range(300):  # 3 s of 10 ms command frames: rest, then 3 mm from 1 s on, 1 um more from 2 s on
        t = k * 0.01 + (0.37e-3 if k >= 100 else 0.0)
        enc.set("pedal_travel", 0.0 if k < 100 else (0.003 if k < 200 else 0.003 + 1e-6))
        sent.append((t, bytes(enc.payload())))
    own = model_responses(inst, model, 1000.0, sent, [t_step, 2.0 + 0.37e-3], hold_ticks=10)
    ticks = model_response_ticks(inst, "pedal_travel", 0.0, 0.003, 1000.0)
    assert own[0] == pytest.approx((ticks - 0.37) * 1e-3, abs=1e-6)
    assert np.isnan(own[1]), "a command that does not change the quantised status has no response"


def test_held_commands_go_out_through_send_periodic_and_an_update_keeps_the_counter_running():
    import threading
    import time

    import can

    from valve_emulators.can.frames import FrameDecoder

    tx = can.Bus(interface="virtual", channel="ecu-periodic-test")
    rx = can.Bus(interface="virtual", channel="ecu-periodic-test")
    got: list[can.Message] = []
    stop = threading.Event()

    def read() -> None:
        while not stop.is_set():
            m = rx.recv(0.05)
            if m is not None:
                got.append(m)

    reader = threading.Thread(target=read)
    reader.start()
    try:
        ecu = EcuEmulator(tx, namespaces=["/brake_valve"])
        ecu.set("/brake_valve", pedal_travel=0.001)
        t0 = time.monotonic()
        ecu.start_periodic()
        assert ecu._thread is None and len(ecu._periodic) == 1  # python-can's task, not the hand-rolled loop
        time.sleep(0.3)
        ecu.set("/brake_valve", pedal_travel=0.003)
        time.sleep(0.3)
        ecu.close()
        span = time.monotonic() - t0  # >= 0.6 s; more on a loaded machine
        n = len(got)
        time.sleep(0.1)
        assert len(got) == n  # stopped with the ECU
    finally:
        stop.set()
        reader.join()
        tx.shutdown()
        rx.shutdown()
    decoder = FrameDecoder(ecu.config.instance("/brake_valve").command)
    decoded = [decoder.decode(m.data) for m in got]
    assert all(reason is None for _, reason in decoded), decoded  # CRC valid, every counter the next one
    pedal = [v["pedal_travel"] for v, _ in decoded]
    assert 0.001 in pedal and 0.003 in pedal and pedal == sorted(pedal)
    # every 10 ms (the DBC cycle) while it ran: none early; a starved sender thread may skip some
    assert 0.5 * span / 0.01 <= len(got) <= span / 0.01 + 2, (len(got), span)


def test_the_check_replays_on_the_valves_own_grid():
    """A valve that is exactly the offline model, on a grid 0.4 tick off the first command: given its grid
    (its node reports ``grid_origin_unix_s``) the check finds no difference; sampled on a grid of its own
    from the first command it reports one that is only the grid's phase."""
    from valve_emulators.can.fidelity import compare, decode_commands, quantised
    from valve_emulators.can.frames import FrameEncoder
    from valve_emulators.models import create
    from valve_emulators.simulate import simulate

    inst = next(i for i in load().instances if i.valve == "brake_valve")
    model = create("brake_valve")
    rate = 1000.0
    enc = FrameEncoder(inst.command, command_defaults(inst))
    sent = []
    for k in range(200):  # 10 ms command frames: a pedal sine
        t = 100.0 + k * 0.01 + 0.2e-3
        enc.set("pedal_travel", 0.004 * (1.0 + np.sin(2 * np.pi * 3.0 * k * 0.01)))
        sent.append((t, bytes(enc.payload())))
    times, inputs = decode_commands(inst, model, sent)
    grid = times[0] - 0.4e-3  # the valve's tick ends: ... grid + n ms ...
    rig = simulate(model, np.r_[grid, times] - grid, np.vstack([inputs[:1], inputs]), rate, duration=1.9)
    specs = [s for f in inst.statuses for s in f.signals if s.topic in model.output_names()]
    columns = {s.topic: quantised(s, rig.column(s.topic)) for s in specs}
    statuses = [(grid + k / rate + 50e-6, {t: float(c[k]) for t, c in columns.items()})
                for k in range(5, len(rig.time), 2)]  # each frame 50 us after the end of the tick it carries
    on_grid = compare(inst, model, rate, sent, statuses, grid_origin=grid - 7 / rate)
    assert max(r.rms_share for r in on_grid) < 1e-9
    off_grid = compare(inst, model, rate, sent, statuses)
    assert max(r.rms_share for r in off_grid) > 1e-3
