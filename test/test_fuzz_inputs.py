"""Fuzzing every input parser (issue 14): accepted and equal to its clean reading, or refused normally.

For each kind of input, hypothesis generates inputs (mostly valid-looking,
many subtly broken, some pure noise) and checks the one contract: the parser
either accepts the input and its result equals what a clean reading of it
gives, or raises that parser's own error (:class:`TraceError`,
:class:`ParameterError`, :class:`RigError`, a CAN reject reason), never
another exception, never a silent change. Examples per test are in
``EXAMPLES``; the whole file runs in about 30 s on one core of this machine
(derandomized, so CI sees the same inputs every run).
"""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from valve_emulators.models import create
from valve_emulators.nodes.updates import ParameterUpdater
from valve_emulators.params import NODE_SETTINGS, ParameterError, ParameterFile, parse_assignments
from valve_emulators.rig.config import RigError, parse_rig
from valve_emulators.simulate import TraceError, check_inputs, read_csv

pytestmark = pytest.mark.slow  # hypothesis: seconds per test

EXAMPLES = {"csv": 300, "csv_bytes": 500, "set": 500, "params": 400, "params_text": 500, "rig": 300,
            "update": 500, "can": 700}


def fuzz(name: str):
    return settings(max_examples=EXAMPLES[name], deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


WORK = Path(tempfile.mkdtemp(prefix="valve_fuzz_"))
BRAKE = create("brake_valve")
BRAKE_NAMES = sorted(BRAKE.parameters)
SETTING_NAMES = sorted(NODE_SETTINGS)
HEADER = ["time", "pedal_travel", "supply_pressure"]
_DECIMAL = re.compile(r"^\s*[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?\s*$")

finite = st.floats(allow_nan=False, allow_infinity=False)
any_float = st.floats()
near_default = st.sampled_from(BRAKE_NAMES).flatmap(
    lambda n: st.tuples(st.just(n), st.floats(min_value=-3.0, max_value=3.0).map(
        lambda e, n=n: float(BRAKE.parameters[n].value or 1e-3) * 10.0 ** e)))
number_text = st.one_of(
    any_float.map(repr), finite.map(lambda v: f"{v:.6e}"), finite.map(lambda v: f"{v:g}"),
    st.integers(-10**6, 10**6).map(str),
    st.sampled_from(["1e30", "-1e-6", "0.00_5", "1_000", "1:30", "017", "0x1F", ".5", "5.", "+3", " 7 ", "1e", "e3",
                     ".inf", "-.inf", ".nan", "nan", "inf", "yes", "no", "true", "~", "", "[1, 2]", "{a: 1}",
                     "!!python/object:os.system 'ls'", "\x00", "1e400", "-0"]),
    st.text(max_size=12),
)


def clean_number(text: str) -> float | None:
    """What a careful reader makes of ``text`` as a number (None: not one)."""
    t = text.strip()
    if t.startswith(("0x", "0o")):
        try:
            return float(int(t[2:], 16 if t[1] == "x" else 8))
        except ValueError:
            return None
    if not _DECIMAL.match(t):
        return None
    v = float(t)
    return v if math.isfinite(v) else None


# -- CSV traces (simulate --inputs) -----------------------------------------------------------
csv_cell = st.one_of(any_float.map(repr), finite.map(lambda v: f"{v:.9e}"), st.just(""),
                     st.sampled_from(["nan", "1_0", "abc", " 1.5 ", "1e999", "0x10", '"2.5"']))


@fuzz("csv")
@given(rows=st.lists(st.lists(csv_cell, min_size=3, max_size=3), min_size=1, max_size=12),
       bom=st.booleans(), crlf=st.booleans(), comment=st.booleans())
def test_csv_traces_are_read_exactly_or_refused_with_a_trace_error(rows, bom, crlf, comment):
    end = "\r\n" if crlf else "\n"
    text = ("# fuzz" + end if comment else "") + ",".join(HEADER) + end + end.join(",".join(r) for r in rows) + end
    path = WORK / "trace.csv"
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    try:
        trace = read_csv(path)
        u = check_inputs(BRAKE, trace)
    except TraceError:
        return
    for j, name in enumerate(HEADER):  # an accepted trace holds finite numbers only, each the one written
        for i, row in enumerate(rows):
            got = trace.time[i] if name == "time" else trace.columns[name][i]
            assert got == clean_number(row[j].strip('"')), (name, row[j], got)
    assert u.shape == (len(rows), 2)


@fuzz("csv_bytes")
@given(data=st.binary(max_size=300), prefix=st.booleans())
def test_any_bytes_as_a_csv_are_a_trace_or_a_trace_error(data, prefix):
    path = WORK / "noise.csv"
    path.write_bytes((b"time,pedal_travel,supply_pressure\n0,0,928696\n" if prefix else b"") + data)
    try:
        check_inputs(BRAKE, read_csv(path))
    except TraceError:
        pass


# -- --set ---------------------------------------------------------------------------------------
@fuzz("set")
@given(name=st.one_of(st.sampled_from(BRAKE_NAMES), st.text(max_size=8)), raw=number_text,
       physics_prefix=st.booleans(), near=near_default)
def test_set_values_are_the_number_written_or_a_parameter_error(name, raw, physics_prefix, near):
    for n, text in ((name, raw), (near[0], repr(near[1]))):
        item = ("physics." if physics_prefix else "") + f"{n}={text}"
        try:
            model = create("brake_valve", overrides=parse_assignments([item]))
        except ParameterError:
            continue
        expected = clean_number(text)
        assert expected is not None, f"--set {item!r} accepted though it is not a number"
        assert model.parameters[n.strip()].value == expected
        lo, hi = BRAKE.parameters[n.strip()].plausible
        assert lo <= expected <= hi


# -- params files ---------------------------------------------------------------------------------
yaml_value = st.one_of(finite, any_float, st.integers(-10**12, 10**12), st.booleans(), st.none(),
                       st.text(max_size=6), st.lists(finite, max_size=3))


@fuzz("params")
@given(physics=st.dictionaries(st.one_of(st.sampled_from(BRAKE_NAMES), st.text(min_size=1, max_size=6)),
                               yaml_value, max_size=4),
       node=st.dictionaries(st.one_of(st.sampled_from([*SETTING_NAMES, "model"]), st.text(min_size=1, max_size=6)),
                            yaml_value, max_size=3),
       near=st.lists(near_default, max_size=3), wrapped=st.booleans())
def test_params_files_give_the_values_written_or_a_parameter_error(physics, node, near, wrapped):
    physics = {**physics, **dict(near)}
    body = {**node, "physics": physics}
    doc = {"/**": {"ros__parameters": body}} if wrapped else body
    path = WORK / "params.yaml"
    path.write_text(yaml.safe_dump(doc))
    try:
        model = create("brake_valve", params_file=path)
    except ParameterError:
        return
    for k, v in physics.items():
        assert isinstance(v, (int, float)) and not isinstance(v, bool) and model.parameters[k].value == float(v)
    for k, v in node.items():
        if k == "model":
            assert v in ("thesis", "finite_reservoir")
        else:
            spec = NODE_SETTINGS[k]
            assert model.file_settings[k].value == float(v) and spec.lower <= float(v) <= spec.upper


@fuzz("params_text")
@given(text=st.one_of(st.text(max_size=200), st.binary(max_size=200)))
def test_any_text_as_a_params_file_is_loaded_or_a_parameter_error(text):
    path = WORK / "params_text.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8", errors="replace"))
    try:
        ParameterFile.load(path)
        create("brake_valve", params_file=path)
    except ParameterError:
        pass


# -- rig files -------------------------------------------------------------------------------------
rig_setting = st.one_of(finite, st.integers(-5, 200), st.text(max_size=4), st.booleans(), st.none())


@fuzz("rig")
@given(valves=st.lists(st.fixed_dictionaries(
    {"valve": st.sampled_from(["brake_valve", "ehpv", "servo_valve", "epva", "nope"]),
     "namespace": st.sampled_from(["/a", "/b", "/truck/front", "a", "/1x", "", "/a/"])},
    optional={"rate_hz": rig_setting, "publish_rate_hz": rig_setting, "input_timeout_s": rig_setting,
              "realtime_priority": rig_setting, "set": st.dictionaries(st.sampled_from(["D4", "L4", "x"]),
                                                                       rig_setting, max_size=2)}),
    min_size=0, max_size=3),
    supervisor=st.dictionaries(st.sampled_from(["max_restarts", "restart_window_s", "stop_timeout_s", "other"]),
                               rig_setting, max_size=3))
def test_rig_files_are_accepted_as_written_or_a_rig_error(valves, supervisor):
    doc = {"rig": {"valves": valves, "supervisor": supervisor}}
    try:
        rig = parse_rig(doc)
    except RigError:
        return
    assert len({v.namespace for v in rig.valves}) == len(rig.valves) == len(valves)
    for inst, entry in zip(rig.valves, valves):
        for key in ("rate_hz", "publish_rate_hz", "input_timeout_s", "realtime_priority"):
            if key in entry:
                spec = NODE_SETTINGS[key]
                assert inst.settings[key] == float(entry[key]) and spec.lower <= inst.settings[key] <= spec.upper
        assert inst.physics == {k: float(v) for k, v in (entry.get("set") or {}).items()}
    for key, value in supervisor.items():
        assert getattr(rig.supervisor, key) == value and value >= 0


# -- node parameter updates (the callback's checks, without ROS) ----------------------------------------
UPDATE_NAMES = [*(f"physics.{n}" for n in BRAKE_NAMES), *SETTING_NAMES, "model", "can_channel", "use_sim_time"]


@fuzz("update")
@given(changes=st.lists(st.tuples(st.sampled_from(UPDATE_NAMES), st.one_of(
    yaml_value, st.sampled_from(["thesis", "finite_reservoir", "full"]))), min_size=1, max_size=3),
    near=st.lists(near_default, max_size=2))
def test_parameter_updates_apply_as_given_or_are_refused_whole(changes, near):
    changes = changes + [(f"physics.{n}", v) for n, v in near]
    updater = ParameterUpdater("brake_valve", "thesis", {k: p.value for k, p in BRAKE.parameters.items()},
                               ["thesis", "finite_reservoir"])
    before = dict(updater.overrides)
    try:
        plan = updater.plan(changes)
    except ParameterError:
        assert updater.overrides == before  # nothing of a refused update is applied
        return
    last = dict(changes)
    for name, value in last.items():
        if name.startswith("physics."):
            assert plan.overrides[name[8:]] == float(value) == plan.model.parameters[name[8:]].value
        elif name in NODE_SETTINGS:
            assert plan.settings[name] == float(value)
        elif name == "model":
            assert plan.variant == value


# -- CAN command frames -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def command_frames():
    from valve_emulators.can.mapping import load

    return [inst.command for inst in load().instances]


_REASONS = {"not_data_frame", "wrong_length", "out_of_range", "repeated_counter", "counter_jump", "bad_crc"}


def test_can_command_frames_decode_or_are_rejected_with_a_reason(command_frames):
    from valve_emulators.can.frames import FrameDecoder, FrameEncoder

    @fuzz("can")
    @given(index=st.integers(0, len(command_frames) - 1), data=st.binary(max_size=12), fd=st.booleans(),
           remote=st.booleans(), values=st.lists(finite, min_size=4, max_size=4))
    def check(index, data, fd, remote, values):
        frame = command_frames[index]
        decoder = FrameDecoder(frame)
        decoded, reason = decoder.decode(data, is_fd=fd and len(data) % 3 == 0, is_remote=remote and len(data) == 5)
        assert (decoded is None) != (reason is None) and (reason is None or reason in _REASONS)
        encoder = FrameEncoder(frame)
        for topic, value in zip(encoder.topics, values):
            encoder.set(topic, value)
        decoded, reason = FrameDecoder(frame).decode(encoder.next_frame())
        assert reason is None, reason
        for spec in frame.signals:
            assert abs(decoded[spec.topic] - encoder.values[spec.topic]) <= abs(spec.scale) / 2 + 1e-9 * (
                1 + abs(encoder.values[spec.topic]))

    check()
