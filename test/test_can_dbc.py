"""The DBC and the mapping file: names, units, ranges agree with the valve models."""

from __future__ import annotations

import textwrap

import cantools.j1939
import pytest
import yaml

from valve_emulators.can.dbc import FLAG_SIGNALS, DbcError, camel, is_j1939, j1939_describe, j1939_frame_id, snake
from valve_emulators.can.mapping import MappingError, default_mapping_path, further_instance_offset, load, parse
from valve_emulators.models import VALVES, model_class

SIGNALS_MD = {  # SIGNALS.md: every valve's inputs and first outputs, fail-safe
    "brake_valve": (["pedal_travel", "supply_pressure"], ["delivery_pressure", "delivery_flow"],
                    {"pedal_travel": 0.0}),
    "ehpv": (["solenoid_current", "port_a_pressure", "port_b_pressure"], ["flow", "conductance"],
             {"solenoid_current": 0.0}),
    "servo_valve": (["current", "supply_pressure", "return_pressure", "load_pressure"],
                    ["load_flow", "spool_position"], {"current": 0.0}),
    "epva": (["solenoid_1", "solenoid_2", "supply_pressure"], ["valve_lift", "cylinder_pressure"],
             {"solenoid_1": 0.0, "solenoid_2": 0.0}),
}


@pytest.fixture(scope="module")
def config():
    return load()


def test_naming_round_trips_for_every_topic_of_every_valve():
    for inputs, outputs, _ in SIGNALS_MD.values():
        for topic in inputs + outputs:
            assert snake(camel(topic)) == topic
    assert camel("pedal_travel") == "PedalTravel" and camel("delivery_pressure") == "DeliveryPressure"
    assert camel("port_a_pressure") == "PortAPressure" and camel("solenoid_1") == "Solenoid1"
    for name in VALVES:
        cls = model_class(name)
        for sig in cls.inputs + cls.outputs:
            assert snake(camel(sig.name)) == sig.name


def test_every_valve_of_signals_md_has_a_command_and_a_status_frame(config):
    for valve, (inputs, outputs, fail_safe) in SIGNALS_MD.items():
        inst = next(i for i in config.instances if i.valve == valve)
        assert inst.command_topics == inputs, f"{valve}: command signals must be all inputs, in order"
        assert inst.status_topics[:len(outputs)] == outputs
        assert inst.fail_safe == fail_safe
        for frame in [inst.command, *inst.statuses]:
            names = [s.name for s in frame.message.signals]
            assert "Counter" in names and "Crc" in names, frame.name
            assert frame.message.length == 8 and frame.cycle_s and frame.cycle_s > 0
        for st in inst.statuses:
            assert set(FLAG_SIGNALS) <= {s.name for s in st.message.signals}


def test_units_are_si_and_pressures_absolute(config):
    si = {"m", "Pa", "A", "m^3/s", "m/s", "1", "m^3/s/sqrt(Pa)"}
    for inst in config.instances:
        for spec in inst.command.signals + [s for st in inst.statuses for s in st.signals]:
            assert spec.unit in si, f"{spec.name}: unit {spec.unit!r}"
            if spec.unit == "Pa" and not spec.difference:
                assert spec.pressure and spec.minimum >= 0.0, f"{spec.name}: absolute pressure cannot be negative"


def test_a_pressure_range_below_zero_is_a_signed_difference():
    """A Pa signal that can be negative is no absolute pressure: Float64 on ROS, like the model's differences."""
    from valve_emulators.can.dbc import SignalSpec

    absolute = SignalSpec("SupplyPressure", "supply_pressure", "Pa", 0.0, 1e6, 25.0, 0.0, 0, 40000)
    signed = SignalSpec("ControlPressureDifference", "control_pressure_difference", "Pa", -1e6, 1e6, 50.0, 0.0,
                        -20000, 20000)
    assert absolute.pressure and not absolute.difference
    assert signed.difference and not signed.pressure


@pytest.mark.parametrize("valve", sorted(VALVES))
def test_frames_agree_with_the_registered_model(config, valve):
    cls = model_class(valve)
    inst = next((i for i in config.instances if i.valve == valve), None)
    assert inst is not None, f"{valve} is registered but has no instance in {default_mapping_path()}"
    inputs = {s.name: s for s in cls.inputs}
    outputs = {s.name: s for s in cls.outputs}
    assert inst.command_topics == list(inputs), "the command frame carries every input, in model order"
    for spec in inst.command.signals:
        sig = inputs[spec.topic]
        assert spec.unit == sig.unit
        assert spec.difference == sig.difference, f"{spec.name}: the bridge and the node would use two message types"
        # never forward what the node would reject
        assert sig.minimum <= spec.minimum and spec.maximum <= sig.maximum, (
            f"{spec.name} [{spec.minimum}, {spec.maximum}] not inside the model's [{sig.minimum}, {sig.maximum}]")
        default_raw = round((sig.default - spec.offset) / spec.scale)
        assert spec.raw_min <= default_raw <= spec.raw_max, f"{spec.name}: the model default is not sendable"
        assert spec.scale <= 0.01 * (spec.maximum - spec.minimum), f"{spec.name}: coarser than 1 % of its range"
    primary = [s.name for s in cls.outputs[:cls.primary_outputs or len(cls.outputs)]]
    for st in inst.statuses:
        for spec in st.signals:
            assert spec.topic in outputs, f"{spec.name} is not an output of {valve}"
            assert spec.unit == outputs[spec.topic].unit
            assert spec.difference == outputs[spec.topic].difference, (
                f"{spec.name}: the bridge and the node would use two message types")
            # the node publishes only these at publish_rate_hz (the rest at internal_publish_rate_hz)
            assert spec.topic in primary, f"{spec.name} is an internal output of {valve}"
    assert dict(cls.fail_safe) == inst.fail_safe


def test_brake_status_resolves_the_published_pressures(config):
    spec = {s.topic: s for s in config.instance("/brake_valve").statuses[0].signals}["delivery_pressure"]
    psi = 6894.75729
    assert spec.scale < 0.01 * psi  # resolution far below the 0.3 psi the node test accepts
    assert spec.maximum > 101325.0 + 200.0 * psi


def test_shipped_ids_are_unique_and_one_valve_uses_extended_ids(config):
    ids = [(f.frame_id, f.is_extended) for i in config.instances for f in [i.command, *i.statuses]]
    assert len(set(ids)) == len(ids)
    assert any(ext for _, ext in ids) and any(not ext for _, ext in ids)
    epva = config.instance("/epva")
    assert epva.command.frame_id == 0x0CEF9000 and epva.statuses[0].frame_id == 0x0CFF4090


def test_the_29_bit_frames_are_j1939_parameter_groups_and_keep_their_ids(config):
    frames = [f for i in config.instances for f in [i.command, *i.statuses]]
    j1939 = [f for f in frames if is_j1939(f.message)]
    assert [f.name for f in j1939] == ["EpvaCommand", "EpvaStatus"]  # VFrameFormat J1939PG
    assert all(f.is_extended for f in j1939) and not any(f.is_extended for f in frames if f not in j1939)
    cmd, st = (cantools.j1939.frame_id_unpack(f.frame_id) for f in j1939)
    assert (cmd.priority, cmd.pdu_format, cmd.pdu_specific, cmd.source_address) == (3, 0xEF, 0x90, 0x00)
    assert (st.priority, st.pdu_format, st.pdu_specific, st.source_address) == (3, 0xFF, 0x40, 0x90)
    assert cantools.j1939.frame_id_pack(3, 0, 0, 0xEF, 0x90, 0x00) == j1939[0].frame_id == 0x0CEF9000
    assert j1939_describe(0x0CEF9000) == "priority 3, PGN 0xEF00, DA 0x90, SA 0x00"
    assert j1939_describe(0x0CFF4090) == "priority 3, PGN 0xFF40, SA 0x90"


def test_j1939_addresses_are_packed_by_cantools(config):
    assert j1939_frame_id(0x0CEF9000, destination=0x91) == 0x0CEF9100
    assert j1939_frame_id(0x0CFF4090, source=0x91) == 0x0CFF4091
    with pytest.raises(DbcError, match="PDU2"):
        j1939_frame_id(0x0CFF4090, destination=0x91)  # a broadcast group has no destination
    with pytest.raises(DbcError, match="0..255|255"):
        j1939_frame_id(0x0CFF4090, source=0x100)
    epva = config.instance("/epva")
    assert further_instance_offset(epva, 1) == {"command": 0x100, "status": 1}
    assert further_instance_offset(epva, 3) == {"command": 0x300, "status": 3}
    assert further_instance_offset(config.instance("/brake_valve"), 2) == 4  # 11-bit: the next pairs of IDs
    with pytest.raises(MappingError, match="J1939 address"):
        further_instance_offset(epva, 0x70)  # source 0x90 + 0x70 > 0xFF


def test_soak_rig_copies_the_epva_at_the_next_j1939_addresses():
    from valve_emulators.soak import soak_rig

    rig = soak_rig(("epva", "brake_valve"), copies=3)
    cfg = load(rig.can_bridge.mapping)
    ids = [(i.command.frame_id, i.statuses[0].frame_id) for i in cfg.instances if i.valve == "epva"]
    assert ids == [(cantools.j1939.frame_id_pack(3, 0, 0, 0xEF, 0x90 + k, 0), 0x0CFF4090 + k) for k in range(3)]


def _rig(extra: str) -> dict:
    base = yaml.safe_load(default_mapping_path().read_text())
    base["instances"] = yaml.safe_load(textwrap.dedent(extra))
    return base


def test_two_brake_valves_and_four_ehpvs_are_only_configuration():
    cfg = parse(_rig("""
        - {namespace: /front_axle, valve: brake_valve}
        - {namespace: /rear_axle, valve: brake_valve, id_offset: 2}
        - {namespace: /boom/pa, valve: ehpv}
        - {namespace: /boom/pb, valve: ehpv, id_offset: 2}
        - {namespace: /boom/at, valve: ehpv, id_offset: 4}
        - {namespace: boom/bt/, valve: ehpv, id_offset: 6, command_timeout_s: 0.05}
        - {namespace: /cyl2, valve: epva, id_offset: {command: 0x100, status: 1}}
    """))
    ids = {i.namespace: (i.command.frame_id, i.statuses[0].frame_id) for i in cfg.instances}
    assert ids["/front_axle"] == (0x180, 0x181) and ids["/rear_axle"] == (0x182, 0x183)
    assert ids["/boom/bt"] == (0x146, 0x147)
    assert ids["/cyl2"] == (0x0CEF9100, 0x0CFF4091)
    assert cfg.instance("/boom/bt").command_timeout_s == 0.05
    assert cfg.instance("/rear_axle").topic("pedal_travel") == "/rear_axle/pedal_travel"


@pytest.mark.parametrize("instances, message", [
    ("[{namespace: /a, valve: brake_valve}, {namespace: /b, valve: brake_valve}]", "collides"),
    ("[{namespace: /a, valve: brake_valve, id_offset: 0x700}]", "11-bit"),
    ("[{namespace: /a, valve: no_such_valve}]", "no entry under valves"),
    ("[{namespace: /a, valve: brake_valve, command_timeout_s: 0}]", "> 0"),
    ("[{namespace: /a, valve: brake_valve, e2e: {profile: crc99}}]", "unknown E2E profile"),
    ("[{namespace: '/1a', valve: brake_valve}]", "invalid ROS namespace"),
    ("[{namespace: /a, valve: brake_valve, offset: 2}]", "unknown key"),
    ("[]", "no instances"),
    ("[{namespace: /a, valve: epva, id_offset: {status: 0x100}}]", "another J1939 parameter group"),
    ("[{namespace: /a, valve: epva, id_offset: 0x10000}]", "another J1939 parameter group"),
])
def test_bad_mappings_are_refused_with_a_reason(instances, message):
    with pytest.raises(MappingError, match=message):
        parse(_rig(instances))


def test_a_fail_safe_must_be_a_command_signal_in_range():
    data = _rig("[{namespace: /a, valve: brake_valve}]")
    data["valves"]["brake_valve"]["fail_safe"] = {"pedal_force": 0.0}
    with pytest.raises(MappingError, match="not signals"):
        parse(data)
    data["valves"]["brake_valve"]["fail_safe"] = {"pedal_travel": 1.0}
    with pytest.raises(MappingError, match="outside"):
        parse(data)


def test_the_fast_frame_layout_packs_and_unpacks_exactly_as_cantools():
    """Every shipped frame, random values (and values half-way between two raw steps: the rounding)."""
    import random

    from valve_emulators.can.frames import Layout

    rng = random.Random(7)
    for inst in load().instances:
        for frame in [inst.command, *inst.statuses]:
            layout = Layout(frame.message)
            assert layout.fast, frame.name
            for _ in range(500):
                physical = {}
                for spec in frame.signals:
                    if rng.random() < 0.3:
                        physical[spec.name] = spec.offset + spec.scale * (rng.randint(spec.raw_min, spec.raw_max) + 0.5)
                    else:
                        physical[spec.name] = rng.uniform(spec.minimum, spec.maximum)
                raw = {s.name: rng.randint(0, 1) for s in frame.message.signals if s.name in ("Fault", "Stale")}
                raw[frame.profile.counter_signal] = rng.randint(0, 15)
                raw[frame.profile.crc_signal] = rng.randint(0, 255)
                data = layout.encode(physical, raw)
                assert data == bytes(frame.message.encode({**physical, **raw}, scaling=True, strict=False,
                                                          padding=False)), (frame.name, physical)
                assert layout.decode_raw(data) == dict(frame.message.decode(data, decode_choices=False,
                                                                            scaling=False))


def test_a_sender_keeps_a_frames_cycle_and_repeats_one_without_a_cycle_every_10_ms(config):
    import dataclasses

    from valve_emulators.can.mapping import DEFAULT_SEND_PERIOD_S

    command = config.instances[0].command
    assert command.send_period_s == command.cycle_s
    assert dataclasses.replace(command, cycle_s=None).send_period_s == DEFAULT_SEND_PERIOD_S == 0.01
