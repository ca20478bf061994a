"""Measured traces for the gap diagnosis: CSV, rosbag2 or a CAN log, on the model's tick grid.

A :class:`Recording` is what a rig measured: the model's inputs (held
between samples, as ``simulate`` holds them) and one or more measured outputs
under the model's output signal names, resampled onto the fixed tick grid of
the model's node rate:

* inputs: zero-order hold (the value of the latest sample at or before each
  tick start), which is exactly what ``simulate`` does when the samples fall on
  ticks;
* measured outputs sampled at least as fast as the ticks: linear
  interpolation at the tick times (a tick farther than two sample periods from
  any finite sample stays NaN, not scored); sampled slower: each sample is
  put on its nearest tick (at most half a tick off) and the ticks between
  samples stay NaN, so the residual is only ever taken where something was
  measured (interpolating a slow recording of a fast signal would invent a gap).

Sources:

* CSV in the ``simulate`` format: ``time`` (s, strictly increasing), one column
  per model input, and the measured outputs under the output names; other
  columns are ignored (and listed in :attr:`Recording.notes`). The demo's CSV
  (inputs as ``command_<input>``) is read as such
  (:func:`~valve_emulators.simulate.from_command_columns`).
* rosbag2 (a directory with ``metadata.yaml``, or a bare ``.mcap`` /
  ``.db3``), read with ``rosbags``: every topic whose last name component is a
  model signal (``/rig/front_axle/delivery_pressure``), ``std_msgs/Float64``
  (``data``) or ``sensor_msgs/FluidPressure`` (``fluid_pressure``); time =
  the message's ``header.stamp`` where it has a header with a non-zero stamp
  (the time the value was sampled), else the bag's receive stamp.
* a CAN log (candump ``-L`` ``.log``, Vector ``.asc`` / ``.blf``, and the
  other formats python-can reads), read with :func:`~valve_emulators.can.logs.read_log`
  (``can.LogReader``) and decoded with the project's DBC through the bridge
  mapping (``config/can_bridge.yaml``, :mod:`valve_emulators.can.mapping`):
  the valve's command frame gives its inputs, its status frame(s) its outputs,
  each value at its frame's time stamp, checked by the frame's E2E profile
  (:class:`~valve_emulators.can.frames.FrameDecoder`).

Anything unusable raises :class:`GapInputError` (the CLI's exit code 2) with a
message that names what is valid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..models.base import ValveModel
from ..simulate import TraceError, from_command_columns, read_csv

#: a measured output with more non-finite samples than this is unusable
MAX_NAN_FRACTION = 0.2
#: inputs may have this many non-finite samples (held over), no more
MAX_INPUT_NAN_FRACTION = 0.01
#: shortest block (s) and sample count the diagnosis accepts to fit or score
MIN_BLOCK_S = 1.0
MIN_BLOCK_SAMPLES = 200


class GapInputError(ValueError):
    """A measured trace the diagnosis cannot use (the message says why)."""


@dataclass
class Recording:
    """One measured trace on the model's tick grid.

    ``time[k] = time[0] + k / rate_hz``; ``inputs[k]`` applies from
    ``time[k]`` to ``time[k + 1]``; ``measured[name][k]`` is the measured
    output at ``time[k]`` (NaN = not measured there).
    """

    name: str
    rate_hz: float
    time: np.ndarray
    inputs: np.ndarray
    measured: dict[str, np.ndarray]
    #: noise standard deviation of each measured output, estimated from the
    #: raw samples (before resampling), see :func:`noise_floor`
    noise: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.time)

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])

    def slice(self, start: int, stop: int, name: str | None = None) -> Recording:
        """Ticks ``start:stop`` as a recording of their own (same grid)."""
        return Recording(name or self.name, self.rate_hz, self.time[start:stop].copy(),
                         self.inputs[start:stop].copy(), {k: v[start:stop].copy() for k, v in self.measured.items()},
                         dict(self.noise), list(self.notes))


@dataclass(frozen=True)
class Block:
    """The ticks ``start:stop`` of a recording, scored as train or held-out data.

    A block is always simulated from its recording's start (the valve's
    history matters), so a held-out block cut from the same trace as the
    training block sees the state the training part left.
    """

    recording: Recording
    start: int
    stop: int
    role: str  # "train" | "heldout"

    @property
    def t_start(self) -> float:
        return float(self.recording.time[self.start])

    @property
    def t_stop(self) -> float:
        return float(self.recording.time[self.stop - 1])

    def describe(self) -> dict:
        return {"recording": self.recording.name, "role": self.role,
                "t_start": round(self.t_start, 6), "t_end": round(self.t_stop, 6),
                "samples": int(self.stop - self.start)}


# ---------------------------------------------------------------------------
# noise floor
# ---------------------------------------------------------------------------
def noise_floor(values: np.ndarray) -> float:
    """Standard deviation of white measurement noise in a sampled signal.

    For white noise of variance s^2 the second difference
    ``y[k+1] - 2 y[k] + y[k-1]`` has variance ``6 s^2``, while a smooth signal
    sampled fast contributes almost nothing to it. The top 2 % of second
    differences (steps, switching edges) are trimmed before the RMS; the
    estimate is the smaller of that and the median one,
    ``median |d2| / (0.6745 sqrt 6)``, which stays unbiased when far more than
    2 % of the samples are fast transients (an engine valve's lift rises 9 mm
    in ten 0.5 ms ticks: the trimmed RMS counts such edges, and a quantised
    reading's steps, as noise). A reading that is exactly constant over most
    samples (a coarse quantiser at rest) has a median of 0: no noise, and the
    gap is what the quantiser explains. Biased low for coloured (low-pass)
    noise: the diagnosis then sees a gap where there is only noise, finds no
    effect that explains it on held-out data and says ``unexplained``, never
    a false attribution.
    """
    y = np.asarray(values, dtype=np.float64)
    y = y[np.isfinite(y)]
    if y.size < 5:
        return 0.0
    d2 = y[2:] - 2.0 * y[1:-1] + y[:-2]
    a = np.sort(np.abs(d2))
    keep = a[: max(1, int(math.ceil(0.98 * a.size)))]
    # the trimmed mean square of a Gaussian under-estimates the full one
    # by the truncated second moment at its 98 % point (0.8735)
    trimmed = math.sqrt(np.mean(keep ** 2) / 0.8735 / 6.0)
    median = float(a[a.size // 2]) / (0.6744897501960817 * math.sqrt(6.0))
    return float(min(trimmed, median))


# ---------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------
def _columns_csv(path: Path, model: ValveModel) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], list[str]]:
    try:
        trace = from_command_columns(read_csv(path, model), model)  # a demo CSV: command_<input> are the inputs
    except TraceError as exc:
        raise GapInputError(str(exc)) from None
    t = trace.time
    if not np.all(np.isfinite(t)):
        raise GapInputError(f"{path}: time column has non-numeric or non-finite values")
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        bad = int(np.argmax(np.diff(t) <= 0)) + 1
        raise GapInputError(f"{path}: time must be strictly increasing (row {bad + 2}: {t[bad]} after {t[bad - 1]})")
    return {name: (t, col) for name, col in trace.columns.items()}, []


def _stamp_s(msg: object) -> float | None:
    """``header.stamp`` of a message in seconds, None without a header or for an unset (zero) stamp."""
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    t = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
    return t if t > 0.0 else None


def _columns_rosbag(path: Path, model: ValveModel) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], list[str]]:
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - rosbags is a requirement
        raise GapInputError(f"{path}: reading rosbag2 needs the 'rosbags' package ({exc})") from None
    wanted = set(model.input_names()) | set(model.output_names())
    notes: list[str] = []
    series: dict[str, tuple[list[float], list[float]]] = {}
    topics: dict[str, str] = {}
    stamped: dict[str, list[int]] = {}  # per signal: [messages timed by header.stamp, by receive time]
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            conns = []
            for c in reader.connections:
                base = c.topic.rstrip("/").rsplit("/", 1)[-1]
                if base not in wanted:
                    continue
                if base in topics and topics[base] != c.topic:
                    raise GapInputError(f"{path}: signal {base!r} is on two topics ({topics[base]}, {c.topic}); "
                                        "record one valve per bag")
                topics[base] = c.topic
                conns.append(c)
            for c, stamp, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, c.msgtype)
                if hasattr(msg, "fluid_pressure"):
                    value = float(msg.fluid_pressure)
                elif hasattr(msg, "data"):
                    value = float(msg.data)
                else:
                    raise GapInputError(f"{path}: topic {c.topic} has type {c.msgtype}; expected std_msgs/Float64 "
                                        "or sensor_msgs/FluidPressure")
                base = c.topic.rstrip("/").rsplit("/", 1)[-1]
                ts, vs = series.setdefault(base, ([], []))
                header_t = _stamp_s(msg)
                count = stamped.setdefault(base, [0, 0])
                count[0 if header_t is not None else 1] += 1
                ts.append(header_t if header_t is not None else stamp * 1e-9)
                vs.append(value)
    except GapInputError:
        raise
    except Exception as exc:
        raise GapInputError(f"{path}: not a readable rosbag2 ({type(exc).__name__}: {exc})") from None
    if not series:
        raise GapInputError(f"{path}: no topic named after a {model.name} signal "
                            f"(inputs: {', '.join(model.input_names())}; outputs: {', '.join(model.output_names())})")
    t0 = min(ts[0] for ts, _ in series.values())
    out = {}
    for name, (ts, vs) in series.items():
        t = np.asarray(ts) - t0
        v = np.asarray(vs)
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        keep = np.concatenate([[True], np.diff(t) > 0])  # same stamp twice: keep the first
        out[name] = (t[keep], v[keep])
    notes.append("rosbag2 topics: " + ", ".join(f"{k} <- {topics[k]}" for k in sorted(topics)))
    by_header = sorted(k for k, (h, r) in stamped.items() if h and not r)
    by_receive = sorted(k for k, (h, r) in stamped.items() if r and not h)
    mixed = sorted(k for k, (h, r) in stamped.items() if h and r)
    notes.append("time: " + "; ".join(text for text in (
        f"header.stamp for {', '.join(by_header)}" if by_header else "",
        f"bag receive time for {', '.join(by_receive)} (no header stamp)" if by_receive else "",
        f"header.stamp where set, else receive time, for {', '.join(mixed)}" if mixed else "") if text))
    return out, notes


#: suffixes read as CAN logs by :func:`load` (python-can's formats; ``.gz`` of each too). ``.csv`` is the
#: ``simulate`` CSV here, not python-can's CSV log
CAN_LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".mf4")


def is_can_log(path: str | Path) -> bool:
    """True if :func:`load` reads ``path`` as a CAN log (by its suffix)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".gz" and len(path.suffixes) >= 2:
        suffix = path.suffixes[-2].lower()
    return suffix in CAN_LOG_SUFFIXES


def _columns_canlog(path: Path, model: ValveModel, *, mapping: str | Path | None = None,
                    namespace: str | None = None) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], list[str]]:
    """``{signal: (times, values)}`` of one valve instance in a CAN log, decoded with the DBC.

    The instance is ``namespace`` of the bridge mapping, else the one instance
    of ``model``'s valve whose frames are in the log. Its command frame gives
    the inputs (held from each frame's time stamp on, as the valve node holds
    a command), its status frame(s) the outputs at their time stamps. Each
    frame is checked as the bridge checks it (:class:`FrameDecoder`: length,
    CRC, counter, ranges): frames with a bad CRC, a wrong length, a repeated
    counter (a stale sender) or a value outside the DBC's range are dropped;
    after a counter jump (frames lost by the logger or the bus) the frame's
    values are kept. An output that never changes in the log (a status
    signal the bench does not measure, sent as a constant) is left out, unless
    it is the only one. Status frames with ``Stale`` = 1 (no fresh valve output)
    give no output values; frames with ``Fault`` = 1 (the valve ran on its
    fail-safe command, not on the logged one) are counted in the notes.
    """
    from ..can import e2e
    from ..can.dbc import FAULT, STALE, DbcError
    from ..can.frames import FrameDecoder
    from ..can.logs import LogFileError, read_log
    from ..can.mapping import InstanceConfig, MappingError
    from ..can.mapping import load as load_mapping

    try:
        config = load_mapping(mapping)
        frames = read_log(path)
    except (LogFileError, MappingError, DbcError, OSError) as exc:
        raise GapInputError(f"{path}: {exc}") from None
    present = {(m.arbitration_id, m.is_extended_id) for m in frames if not m.is_error_frame}

    def keys(inst: InstanceConfig) -> list[tuple[int, bool]]:
        return [(f.frame_id, f.is_extended) for f in [inst.command, *inst.statuses]]

    if namespace is not None:
        try:
            inst = config.instance(namespace)
        except MappingError as exc:
            raise GapInputError(f"{path}: {exc}") from None
        if inst.valve != model.name:
            raise GapInputError(f"{path}: instance {inst.namespace} is a {inst.valve}, not a {model.name}")
    else:
        mine = [i for i in config.instances if i.valve == model.name]
        if not mine:
            raise GapInputError(f"{path}: the CAN mapping has no {model.name} instance")
        found = [i for i in mine if any(k in present for k in keys(i))]
        if len(found) > 1:
            raise GapInputError(f"{path}: frames of several {model.name} instances "
                                f"({', '.join(i.namespace for i in found)}); choose one (namespace)")
        if not found:
            want = ", ".join(f"{i.namespace}: {i.command.label} {i.command.name}, "
                             + ", ".join(f"{f.label} {f.name}" for f in i.statuses) for i in mine)
            raise GapInputError(f"{path}: no frame of a {model.name} in the log ({len(frames)} frames); "
                                f"expected {want}")
        inst = found[0]
    decoders = {(f.frame_id, f.is_extended): (role, FrameDecoder(f))
                for role, f in [("command", inst.command)] + [("status", s) for s in inst.statuses]}
    series: dict[str, tuple[list[float], list[float]]] = {}
    dropped: dict[str, int] = {}
    lost = stale = fault = used = 0
    for msg in sorted(frames, key=lambda m: m.timestamp):
        entry = decoders.get((msg.arbitration_id, msg.is_extended_id))
        if entry is None or msg.is_error_frame:
            continue
        role, decoder = entry
        values, reason = decoder.decode(msg.data, is_fd=msg.is_fd, is_remote=msg.is_remote_frame)
        if reason == e2e.COUNTER_JUMP:  # frames were lost before this one; its data are fresh and intact
            lost += 1
            decoder.reset()
            values, reason = decoder.decode(msg.data, is_fd=msg.is_fd, is_remote=msg.is_remote_frame)
        if values is None:
            dropped[f"{role} {reason}"] = dropped.get(f"{role} {reason}", 0) + 1
            continue
        used += 1
        if values.pop(FAULT, 0.0):
            fault += 1
        if values.pop(STALE, 0.0):
            stale += 1
            continue
        for topic, value in values.items():
            ts, vs = series.setdefault(topic, ([], []))
            ts.append(float(msg.timestamp))
            vs.append(float(value))
    if not series:
        why = ", ".join(f"{v} {k}" for k, v in dropped.items())
        raise GapInputError(f"{path}: no usable {inst.namespace} frame ({why})")
    # a status signal that never changes is a frame-layout placeholder, not a measurement (its range
    # would be 0); left out. Inputs are kept (a constant supply pressure is a measured input)
    outputs = set(model.output_names())
    constant = sorted(k for k, (_, vs) in series.items() if k in outputs and min(vs) == max(vs))
    if constant and len(constant) < len([k for k in series if k in outputs]):
        for k in constant:
            del series[k]
    else:
        constant = []
    t0 = min(ts[0] for ts, _ in series.values())
    out = {}
    for name, (ts, vs) in series.items():
        t = np.asarray(ts) - t0
        v = np.asarray(vs)
        keep = np.concatenate([[True], np.diff(t) > 0])  # same stamp twice: keep the first
        out[name] = (t[keep], v[keep])
    notes = [f"CAN log: {used} frames of {inst.namespace} ({inst.command.label} {inst.command.name}, "
             + ", ".join(f"{f.label} {f.name}" for f in inst.statuses) + f") decoded with {config.dbc_path.name}"]
    if constant:
        notes.append(f"constant status signal(s) not scored (never change in the log): {', '.join(constant)}")
    if dropped:
        notes.append("CAN frames dropped: " + ", ".join(f"{v} {k}" for k, v in sorted(dropped.items())))
    if lost:
        notes.append(f"CAN counter jumps (frames lost before): {lost}")
    if stale:
        notes.append(f"CAN status frames with Stale = 1 (no output values taken): {stale}")
    if fault:
        notes.append(f"CAN frames with Fault = 1 (the valve ran on its fail-safe command): {fault}")
    return out, notes


def load(path: str | Path, model: ValveModel, *, rate_hz: float | None = None,
         can_mapping: str | Path | None = None, can_namespace: str | None = None) -> Recording:
    """Read a CSV, rosbag2 or CAN log recording and put it on the model's tick grid.

    ``can_mapping`` (default: the shipped ``config/can_bridge.yaml``, with its
    DBC) and ``can_namespace`` (the valve instance; default: the one of
    ``model``'s valve whose frames are in the log) apply to CAN logs only.
    """
    path = Path(path)
    if not path.exists():
        raise GapInputError(f"{path}: no such file or directory")
    if path.is_dir() or path.suffix in (".mcap", ".db3"):
        columns, notes = _columns_rosbag(path, model)
    elif is_can_log(path):
        columns, notes = _columns_canlog(path, model, mapping=can_mapping, namespace=can_namespace)
    else:
        columns, notes = _columns_csv(path, model)
    return to_grid(path.name, columns, model, rate_hz=rate_hz, notes=notes)


def to_grid(name: str, columns: dict[str, tuple[np.ndarray, np.ndarray]], model: ValveModel, *,
            rate_hz: float | None = None, notes: list[str] | None = None) -> Recording:
    """Resample ``{signal: (times, values)}`` onto the model's tick grid (see module doc)."""
    notes = list(notes or [])
    rate = float(rate_hz or model.default_rate_hz)
    inputs = model.input_names()
    outputs = model.output_names()
    missing = [n for n in inputs if n not in columns]
    if missing:
        raise GapInputError(f"{name}: missing input column(s) {', '.join(missing)}; {model.name} needs "
                            f"time, {', '.join(inputs)} and at least one of its outputs ({', '.join(outputs)})")
    measured_names = [n for n in outputs if n in columns]
    if not measured_names:
        raise GapInputError(f"{name}: no measured output; name at least one column after a {model.name} output: "
                            f"{', '.join(outputs)}")
    ignored = sorted(set(columns) - set(inputs) - set(outputs))
    if ignored:
        notes.append(f"ignored columns: {', '.join(ignored)}")
    # the common time span of every used signal
    used = inputs + measured_names
    t_lo = max(float(columns[n][0][0]) for n in used)
    t_hi = min(float(columns[n][0][-1]) for n in used)
    if not t_hi > t_lo:
        raise GapInputError(f"{name}: the input and output signals do not overlap in time")
    n = int(math.floor((t_hi - t_lo) * rate + 1e-9)) + 1
    grid = t_lo + np.arange(n) / rate
    if n < MIN_BLOCK_SAMPLES:
        raise GapInputError(f"{name}: too short: {n} ticks at {rate:g} Hz ({t_hi - t_lo:.3g} s); "
                            f"the diagnosis needs at least {2 * MIN_BLOCK_S:g} s to fit and score")
    u = np.zeros((n, len(inputs)))
    for j, sig in enumerate(inputs):
        t, v = columns[sig]
        v = np.asarray(v, dtype=np.float64)
        bad = ~np.isfinite(v)
        if bad.mean() > MAX_INPUT_NAN_FRACTION:
            raise GapInputError(f"{name}: input {sig} has {int(bad.sum())} of {v.size} non-finite samples "
                                f"(at most {MAX_INPUT_NAN_FRACTION:.0%} can be held over)")
        if bad.any():
            if bad[0]:
                first = int(np.argmax(~bad))
                v[:first] = v[first]
            for i in np.flatnonzero(np.isnan(v) | ~np.isfinite(v)):
                v[i] = v[i - 1]
            notes.append(f"{sig}: {int(bad.sum())} non-finite sample(s) held over")
        idx = np.searchsorted(t, grid + 1e-9 / rate, side="right") - 1
        u[:, j] = v[np.clip(idx, 0, len(v) - 1)]
        reasons = [model.check_input(sig, float(x)) for x in (u[:, j].min(), u[:, j].max())]
        reasons = [r for r in reasons if r]
        if reasons:
            raise GapInputError(f"{name}: {reasons[0]}")
    measured: dict[str, np.ndarray] = {}
    noise: dict[str, float] = {}
    for sig in measured_names:
        t, v = columns[sig]
        t = np.asarray(t, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        ok = np.isfinite(v)
        if ok.mean() < 1.0 - MAX_NAN_FRACTION or ok.sum() < MIN_BLOCK_SAMPLES:
            raise GapInputError(f"{name}: output {sig} has {int((~ok).sum())} of {v.size} non-finite samples "
                                f"(at most {MAX_NAN_FRACTION:.0%} allowed)")
        tf, vf = t[ok], v[ok]
        period = float(np.median(np.diff(tf))) if tf.size > 1 else 1.0 / rate
        if period * rate <= 1.0 + 1e-6:
            y = np.interp(grid, tf, vf)
            # ticks far from any finite sample are not measured
            pos = np.searchsorted(tf, grid)
            left = np.abs(grid - tf[np.clip(pos - 1, 0, tf.size - 1)])
            right = np.abs(tf[np.clip(pos, 0, tf.size - 1)] - grid)
            far = np.minimum(left, right) > 2.0 * period + 1e-12
            y[far] = np.nan
        else:
            y = np.full(n, np.nan)
            k = np.rint((tf - t_lo) * rate).astype(np.int64)
            inside = (k >= 0) & (k < n)
            y[k[inside]] = vf[inside]
        measured[sig] = y
        noise[sig] = noise_floor(vf)
        if (~ok).any():
            notes.append(f"{sig}: {int((~ok).sum())} non-finite sample(s) not scored")
    rates = {float(np.median(np.diff(columns[s][0]))) for s in used if len(columns[s][0]) > 1}
    if any(abs(r * rate - 1.0) > 1e-6 for r in rates):
        notes.append(f"resampled onto the {rate:g} Hz tick grid (inputs held; outputs interpolated, or each sample "
                     "on its nearest tick where slower than the ticks)")
    return Recording(name, rate, grid, u, measured, noise, notes)


# ---------------------------------------------------------------------------
# train / held-out split
# ---------------------------------------------------------------------------
def split(recording: Recording, train_fraction: float = 0.6) -> tuple[Block, Block, str]:
    """Contiguous train and held-out blocks of one trace, and how they were cut.

    The first ``train_fraction`` of the ticks train, the rest is held out; the
    cut is moved (by at most 10 % of the trace) to the tick where the command
    inputs have been still the longest, so a transient is not cut in two. Both
    blocks must last :data:`MIN_BLOCK_S` and move the inputs, else
    :class:`GapInputError`.
    """
    n = len(recording)
    rate = recording.rate_hz
    need = max(MIN_BLOCK_SAMPLES, int(MIN_BLOCK_S * rate))
    if n < 2 * need:
        raise GapInputError(f"{recording.name}: too short to split into train and held-out blocks "
                            f"({recording.duration:.3g} s; at least {2 * need / rate:.3g} s needed, "
                            "or give --heldout)")
    cut = int(round(train_fraction * n))
    lo, hi = max(need, cut - n // 10), min(n - need, cut + n // 10)
    moving = np.any(np.diff(recording.inputs, axis=0) != 0.0, axis=1)
    still = np.zeros(n, dtype=np.int64)  # ticks since the inputs last moved
    run = 0
    for k in range(1, n):
        run = 0 if moving[k - 1] else run + 1
        still[k] = run
    if hi > lo:
        window = still[lo:hi]
        if window.max() > 0:
            best = np.flatnonzero(window == window.max())
            cut = lo + int(best[np.argmin(np.abs(best + lo - cut))])
    cut = min(max(cut, need), n - need)
    train = Block(recording, 0, cut, "train")
    heldout = Block(recording, cut, n, "heldout")
    for blk in (train, heldout):
        seg = recording.inputs[blk.start:blk.stop]
        if not np.any(np.ptp(seg, axis=0) > 0):
            raise GapInputError(f"{recording.name}: the {blk.role} block ({blk.t_start:.3g}-{blk.t_stop:.3g} s) "
                                "does not move any input; give a trace with excitation in both parts or --heldout")
    how = (f"one trace split into contiguous blocks: train {train.t_start:.3f}-{train.t_stop:.3f} s "
           f"({cut / n:.0%}), held-out {heldout.t_start:.3f}-{heldout.t_stop:.3f} s; the cut is placed where the "
           "inputs were still longest near 60 %; the held-out block is simulated on from the trace start")
    return train, heldout, how


def whole(recording: Recording, role: str) -> Block:
    """A whole recording as one block (given with ``--heldout``)."""
    if not np.any(np.ptp(recording.inputs, axis=0) > 0):
        raise GapInputError(f"{recording.name}: no input moves; a {role} trace needs excitation")
    return Block(recording, 0, len(recording), role)


def save_csv(recording: Recording, path: str | Path, model: ValveModel) -> Path:
    """Write ``recording`` in the ``simulate`` CSV format (time, inputs, measured outputs)."""
    from ..simulate import signal_units, write_csv

    names = model.input_names() + [s for s in model.output_names() if s in recording.measured]
    values = np.column_stack([recording.inputs] + [recording.measured[s] for s in names[len(model.input_names()):]])
    write_csv(path, recording.time, names, values, signal_units(model))
    return Path(path)
