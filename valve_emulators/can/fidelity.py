"""Does the rig emulate the offline physics? Recorded CAN traffic against ``simulate``.

An ECU emulator with ``record=True`` keeps every command frame it sent (at
the instant the valve's endpoint stamps it on receive where the bus tells:
the in-process bus, ``udp_loopback``; on SocketCAN the instant just before
the send) and every status frame it received (its bus timestamp and
values). :func:`compare` decodes the command frames exactly as
the valve did (DBC scaling, so the same quantised values), replays them
through the very stepper the valve runs (:func:`valve_emulators.simulate.simulate`,
each command placed at its recorded instant, held until the next, on the
valve's own tick grid), and compares every status frame with the offline
output of the newest tick that had ended when the frame went out, quantised
by the same DBC signal.

The figure is the RMS of rig minus offline over the status frames, as a share
of the offline output's range over the run: 0 for a rig that emulates the
model exactly; what is left is the rig's timing (inputs applied late,
status data older than the newest tick, ticks late) and quantisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..models.base import ValveModel
from .frames import Layout
from .mapping import InstanceConfig


@dataclass
class Fidelity:
    """One status signal of one instance: rig against offline."""

    namespace: str
    signal: str
    frames: int
    rms: float
    range: float
    unit: str

    @property
    def rms_share(self) -> float:
        """RMS of rig minus offline, as a share of the offline range (0.01 = 1 %)."""
        return self.rms / self.range if self.range > 0 else float("nan")


def command_values(inst: InstanceConfig, sent: list[tuple[float, bytes]]) -> tuple[np.ndarray, np.ndarray]:
    """``(times, values)``: each sent command frame's signals (columns: ``inst.command_topics``), DBC-decoded."""
    layout = Layout(inst.command.message)
    specs = inst.command.signals
    values = np.empty((len(sent), len(specs)))
    for i, (_t, data) in enumerate(sent):
        raw = layout.decode_raw(data)
        values[i] = [spec.offset + spec.scale * raw[spec.name] for spec in specs]
    return np.array([t for t, _ in sent]), values


def decode_commands(inst: InstanceConfig, model: ValveModel,
                    sent: list[tuple[float, bytes]]) -> tuple[np.ndarray, np.ndarray]:
    """``(times, inputs)``: the model inputs each sent command frame set (DBC-quantised), from then on."""
    layout = Layout(inst.command.message)
    names = model.input_names()
    u = model.default_inputs().astype(float)
    times, rows = [], []
    for t, data in sent:
        raw = layout.decode_raw(data)
        for spec in inst.command.signals:
            if spec.topic in names:
                u[names.index(spec.topic)] = spec.offset + spec.scale * raw[spec.name]
        if times and t <= times[-1]:
            t = times[-1] + 1e-9  # two sends within the clock's resolution: keep their order
        times.append(t)
        rows.append(u.copy())
    return np.array(times), np.array(rows)


def quantised(spec: Any, values: np.ndarray) -> np.ndarray:
    """``values`` as the status frame's DBC signal ``spec`` carries them (clipped, scaled, rounded)."""
    return spec.offset + spec.scale * np.round((np.clip(values, spec.minimum, spec.maximum) - spec.offset)
                                               / spec.scale)


def status_cycle_ticks(inst: InstanceConfig, rate_hz: float) -> int:
    """The instance's (first) status cycle in ticks: how long a change must last to be on the bus."""
    return max(1, int(round(inst.statuses[0].cycle_s * rate_hz)))


def model_responses(inst: InstanceConfig, model: ValveModel, rate_hz: float, sent: list[tuple[float, bytes]],
                    t_commands: list[float], hold_ticks: int | None = None) -> np.ndarray:
    """Per command instant in ``t_commands``: the model's own response to the commands ``sent``, offline.

    ``simulate`` of every recorded command frame (each at its recorded instant,
    as :func:`compare`); for each instant, the seconds until the end of the
    first tick after which the status frame's quantised signals differ from
    what they were at that instant and stay different for ``hold_ticks``
    ticks (default: a status cycle; a blip between two status frames is never on the bus). What a
    valve with friction, a latch or a delay does after a step depends on
    its state, so a rig's command-to-status latency is judged against this,
    step by step. NaN where nothing changes before the end of ``sent``.
    """
    from ..simulate import simulate

    hold_ticks = status_cycle_ticks(inst, rate_hz) if hold_ticks is None else hold_ticks
    times, inputs = decode_commands(inst, model, sent)
    t0 = times[0]
    horizon = max(max(t_commands) - t0 + 2.0, times[-1] - t0)
    result = simulate(model, times - t0, inputs, rate_hz, duration=horizon)
    names = model.output_names()
    specs = [sp for f in inst.statuses for sp in f.signals if sp.topic in names]
    q = np.stack([quantised(sp, result.column(sp.topic)) for sp in specs], axis=1)
    out = np.full(len(t_commands), np.nan)
    for i, tc in enumerate(t_commands):
        k0 = int(np.floor((tc - t0) * rate_hz + 1e-9))  # row k ends at k / rate: the state at the command
        if not 0 <= k0 < len(q):
            continue
        changed = np.any(q[k0 + 1:] != q[k0], axis=1)
        for j in np.flatnonzero(changed):
            if changed[j:j + hold_ticks].all():
                out[i] = (k0 + 1 + j) / rate_hz - (tc - t0)
                break
    return out


def compare(inst: InstanceConfig, model: ValveModel, rate_hz: float, sent: list[tuple[float, bytes]],
            statuses: list[tuple[float, dict[str, float]]], grid_origin: float | None = None) -> list[Fidelity]:
    """Rig (``statuses``) against ``simulate`` of the ``sent`` commands, per status signal.

    ``grid_origin``: a wall-clock instant at which one of the valve's ticks
    ended (its node reports it: ``grid_origin_unix_s``). The offline ticks
    then end where the valve's do, so a frame is compared with the offline
    state at the instant its data describe; without it the offline grid
    starts at the first command, up to a tick off the valve's (at the EPVA's
    fast lift edges that alone is worth several % of the range).
    """
    from ..simulate import simulate

    if len(sent) < 2 or not statuses:
        raise ValueError(f"{inst.namespace}: nothing to compare ({len(sent)} commands, {len(statuses)} statuses)")
    times, inputs = decode_commands(inst, model, sent)
    t0 = times[0]
    if grid_origin is not None:  # the valve's grid instant at or before the first command
        t0 = grid_origin + np.floor((times[0] - grid_origin) * rate_hz + 1e-9) / rate_hz
        times, inputs = np.r_[t0, times], np.vstack([inputs[:1], inputs])
    t_last = max(t for t, _ in statuses)
    result = simulate(model, times - t0, inputs, rate_hz, duration=t_last - t0)
    names = model.output_names()
    out = []
    specs = [s for f in inst.statuses for s in f.signals]
    stamps = np.array([t for t, _ in statuses]) - t0
    # the newest offline tick that had ended when the frame went out (row k of ``result`` ends at k / rate)
    rows = np.floor(stamps * rate_hz + 1e-9).astype(int)
    keep = (rows >= 1) & (rows < len(result.time))
    for spec in specs:
        if spec.topic not in names:
            continue
        q = quantised(spec, result.column(spec.topic))
        rig = np.array([v.get(spec.topic, np.nan) for _, v in statuses])
        diff = (rig - q[np.clip(rows, 0, len(q) - 1)])[keep]
        diff = diff[np.isfinite(diff)]
        span = q[1:].max() - q[1:].min() if len(q) > 1 else 0.0
        out.append(Fidelity(inst.namespace, spec.topic, len(diff), float(np.sqrt(np.mean(diff**2))) if len(diff)
                            else float("nan"), float(span), spec.unit))
    return out


def format_table(rows: list[Fidelity], goal: float = 0.01) -> str:
    lines = ["| instance | status signal | frames | RMS rig - offline | offline range | RMS / range | "
             f"goal <= {goal:.0%} |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        ok = "met" if r.rms_share <= goal else "missed"
        lines.append(f"| {r.namespace} | {r.signal} | {r.frames} | {r.rms:.4g} {r.unit} | {r.range:.4g} {r.unit} | "
                     f"{r.rms_share:.2%} | {ok} |")
    return "\n".join(lines)
