"""``valve-emulators bench can [-- OPTIONS]``: command-to-status latency and throughput of the HIL path.

Measured on the bus, as an ECU sees it, with every valve of the rig running
at once (default: the default rig's six valves, each its own CAN endpoint),
as :class:`~valve_emulators.rig.session.RigSession` runs them (node processes
on SocketCAN, else on ``udp_loopback``; in this process on python-can's
virtual bus with ``--bus virtual``; the report says which):

* latency per valve: from a command frame on the bus (its bus timestamp) to
  the first status frame that differs from the steady status before it,
  over ``--samples`` steps between the two levels of the mapping's ``bench:``
  entry. The valve *model* needs some time before its quantised status can
  change at all (computed offline with the same model and quantisation:
  ``model_response_ticks``, a step in the middle of a tick); the emulator's
  own latency is the rest, and the goal is its p99 <= one status cycle + 2
  ticks. The report splits the mean into the model's response, the output
  thread's hand-over (Python, from the nodes' diagnostics; none where the
  valve's real-time loop sends its status frames itself,
  ``status_frames_from_loop``) and the wait for the next status instant of the
  cycle (the frame wait);
* throughput: valid, changing command frames offered at increasing rates
  for ``--seconds`` each; the highest rate with no frame lost or dropped
  (the endpoints' counters) is "sustained".

Timing lives here, never in pass/fail tests. ``tools/vcan-run`` runs it on
real SocketCAN inside User-Mode Linux, but that guest has one slow CPU: its
numbers say nothing about a real machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import random
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..cli.common import positive_float, positive_floats, positive_int
from ..models import create
from ..rig.config import instance_model
from .ecu import EcuEmulator, StatusReading, command_defaults
from .fidelity import model_responses, status_cycle_ticks
from .frames import FrameEncoder
from .mapping import InstanceConfig


def _parser() -> argparse.ArgumentParser:
    from ..rig.session import add_bus_option

    p = argparse.ArgumentParser(prog="valve-emulators bench can", description=__doc__.split("\n\n")[0])
    p.add_argument("--rig", default="rig_default.yaml", help="rig file with a can: section (default: the default rig)")
    p.add_argument("--valves", default="", help="measure only these valves (comma-separated; all still run)")
    p.add_argument("--samples", type=positive_int, default=30, help="latency samples per valve")
    add_bus_option(p)
    p.add_argument("--fps", type=positive_floats, default=(2000.0, 4000.0, 8000.0),
                   help="offered command frame rates, frames/s")
    p.add_argument("--seconds", type=positive_float, default=2.0, help="seconds per throughput step")
    return p


# -- offline: when can the status change at all? ---------------------------------------------
def model_response_ticks(inst: InstanceConfig, signal: str, low: float, high: float, rate_hz: float,
                         max_ticks: int = 1000) -> int | None:
    """Ticks after a mid-tick step ``low -> high`` until the quantised status differs (offline) and
    stays different for a status cycle (a one-tick blip between two status frames is never on the bus)."""
    from ..stepper import FixedRateStepper

    model = create(inst.valve)
    names = model.input_names()
    u0 = np.array([command_defaults(inst).get(n, d) for n, d in zip(names, model.default_inputs())])
    u0[names.index(signal)] = low
    u1 = u0.copy()
    u1[names.index(signal)] = high
    rest = model.rest_state(u0)
    st = FixedRateStepper(model, rate_hz, state=rest, inputs=u0, rest_state=rest)
    encs = [FrameEncoder(f) for f in inst.statuses]
    out_names = model.output_names()

    def payload() -> list[bytes]:
        y = st.outputs()
        for enc in encs:
            for t in enc.topics:
                enc.set(t, y[out_names.index(t)])
        return [bytes(e.payload()) for e in encs]

    for _ in range(3):
        st.tick(u0)
    before = payload()
    hold = status_cycle_ticks(inst, rate_hz)
    st.tick(events=[(st.time + 0.5 / rate_hz, u1)])
    changed: list[bool] = []
    for _ in range(max_ticks + hold):
        changed.append(payload() != before)
        st.tick(u1)
    for k in range(max_ticks):
        if all(changed[k:k + hold]):
            return k + 1
    return None


# -- measurements ------------------------------------------------------------------------------
class _Probe:
    """The step's command frame (bus timestamp of the first frame with the new value), the first changed status."""

    def __init__(self, ecu: EcuEmulator) -> None:
        self.ecu = ecu
        self.cond = threading.Condition()
        self.ns = ""
        self.pre: dict[str, float] | None = None
        self.sent_before = 0
        self.t_status: float | None = None
        ecu.listeners.append(self._status)

    def arm(self, inst: InstanceConfig, pre: dict[str, float]) -> None:
        with self.cond:
            self.ns = inst.namespace
            self.pre = pre
            self.t_status = None
            self.sent_before = len(self.ecu.sent_log[inst.namespace])

    def t_command(self) -> float | None:
        log = self.ecu.sent_log[self.ns]
        return log[self.sent_before][0] if len(log) > self.sent_before else None

    def _status(self, r: StatusReading) -> None:
        if r.namespace != self.ns or self.t_status is not None or self.pre is None:
            return
        t_cmd = self.t_command()
        if t_cmd is not None and r.timestamp > t_cmd and r.values != self.pre:
            with self.cond:
                self.t_status = r.timestamp
                self.cond.notify_all()

    def wait(self, timeout: float) -> float | None:
        with self.cond:
            self.cond.wait_for(lambda: self.t_status is not None, timeout)
            t_cmd = self.t_command()
            if self.t_status is None or t_cmd is None:
                return None
            return self.t_status - t_cmd


def _steady(ecu: EcuEmulator, ns: str, n: int = 5) -> dict[str, float] | None:
    hist = ecu.history[ns][-n:]
    if len(hist) < n or any(h.values != hist[-1].values for h in hist):
        return None
    return dict(hist[-1].values)


def measure_latency(ecu: EcuEmulator, probe: _Probe, inst: InstanceConfig,
                    samples: int) -> tuple[list[tuple[float, bool, float]], int]:
    """``([(latency s, step up?, command frame's send instant), ...], unsteady)``: steps alternate between
    the ``bench:`` levels."""
    spec = inst.bench
    signal = spec.get("input") or inst.command.signals[0].topic
    low, high = float(spec.get("low", 0.0)), float(spec.get("high", 0.0))
    settle = float(spec.get("settle_s", 0.3))
    cycle = inst.command.send_period_s
    out: list[tuple[float, bool, float]] = []
    unsteady = 0
    level = low
    ecu.set_values(inst.namespace, {signal: low})
    time.sleep(max(settle, 1.0))
    for _ in range(samples):
        target = high if level == low else low
        time.sleep(settle + random.uniform(0.0, cycle))
        deadline = time.monotonic() + 3.0
        pre = _steady(ecu, inst.namespace)
        while pre is None and time.monotonic() < deadline:
            time.sleep(0.01)
            pre = _steady(ecu, inst.namespace)
        if pre is None:
            unsteady += 1
            continue
        probe.arm(inst, pre)
        ecu.set_values(inst.namespace, {signal: target})
        lat = probe.wait(2.0)
        t_cmd = probe.t_command()
        if lat is not None and t_cmd is not None:
            out.append((lat, target == high, t_cmd))
        level = target
    ecu.set_values(inst.namespace, command_defaults(inst))
    return out, unsteady


def _endpoint_counts(session: Any, after: float, timeout: float = 5.0) -> dict[str, dict[str, float]] | None:
    """Per instance, the endpoint's frames_in and drops from a report made after ``after``."""
    deadline = time.monotonic() + timeout
    names = {v.namespace: v.node_name for v in session.rig.valves}
    while time.monotonic() < deadline:
        snap = session.monitor.all()
        out = {}
        for ns, node in names.items():
            st = next((v for k, v in snap.items() if k.startswith(node + ": CAN instance")), None)
            if st is None or st.received < after:
                break
            out[ns] = {"in": float(st.values.get("frames_in", 0)),
                       "dropped": sum(float(v) for k, v in st.values.items() if k.startswith("dropped."))}
        else:
            return out
        time.sleep(0.05)
    return None


def measure_throughput(ecu: EcuEmulator, session: Any, fps: float, seconds: float) -> dict[str, Any]:
    """Offer ``fps`` valid, changing command frames/s (round robin over the instances) for ``seconds``."""
    import can

    ecu.stop()
    insts = session.config.instances
    time.sleep(1.2)
    before = _endpoint_counts(session, time.monotonic() - 0.0)
    sent = 0
    t0 = time.monotonic()
    n = int(fps * seconds)
    k = 0
    while k < n:
        due = int((time.monotonic() - t0) * fps) + 1
        while k < min(due, n):
            inst = insts[k % len(insts)]
            sig = inst.command.signals[0]
            ecu.set_values(inst.namespace, {sig.topic: sig.minimum + (sig.maximum - sig.minimum)
                                            * (0.1 + 0.05 * ((k // len(insts)) % 7))})
            try:
                ecu.send_once(inst.namespace)
                sent += 1
            except can.CanError:
                time.sleep(0.0005)  # transmit queue full: this frame is lost, the next one a counter jump
            k += 1
        time.sleep(0.0005)
    elapsed = time.monotonic() - t0
    t_end = time.monotonic()
    for inst in insts:
        ecu.set_values(inst.namespace, command_defaults(inst))
    after = _endpoint_counts(session, t_end + 0.1)
    ecu.start()
    res: dict[str, Any] = {"offered_fps": fps, "achieved_fps": sent / elapsed, "sent": sent}
    if before is None or after is None:
        res.update(received=None, dropped=None, lost=None)
        return res
    received = sum(after[ns]["in"] - before[ns]["in"] for ns in after)
    dropped = sum(after[ns]["dropped"] - before[ns]["dropped"] for ns in after)
    res.update(received=received, dropped=dropped, lost=sent - received)
    return res


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv or [])
    from ..rig.config import RigError, load_rig
    from ..rig.session import RigSession

    try:
        rig = load_rig(args.rig)
    except RigError as exc:
        print(f"valve-emulators: error: {exc}", file=sys.stderr)
        return 2
    wanted = [v for v in args.valves.split(",") if v]
    work = Path(tempfile.mkdtemp(prefix="can_bench_"))
    session = RigSession(rig, work, bus=args.bus)
    print(f"CAN bench: {session.description}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPU(s), Linux {platform.release()}, "
          f"python {platform.python_version()}, load average {os.getloadavg()[0]:.2f}", flush=True)
    rows = []
    fps_rows = []
    delays: dict[str, float] = {}
    try:
        session.start()
        ecu = session.open_ecu(history=50, record=True)
        ecu.start()
        session.wait_live(ecu, 300.0)
        probe = _Probe(ecu)
        for rv in rig.valves:
            if wanted and rv.valve not in wanted:
                continue
            inst = session.config.instance(rv.namespace)
            model, rate = instance_model(rv)
            spec = inst.bench
            signal = spec.get("input") or inst.command.signals[0].topic
            low, high = float(spec.get("low", 0.0)), float(spec.get("high", 0.0))
            k = (model_response_ticks(inst, signal, low, high, rate),
                 model_response_ticks(inst, signal, high, low, rate))
            print(f"{rv.namespace} ({rv.valve}): {args.samples} steps of {signal} {spec.get('low')} <-> "
                  f"{spec.get('high')} ...", flush=True)
            t_start = time.monotonic()
            lat, unsteady = measure_latency(ecu, probe, inst, args.samples)
            # the model's own response to each step, from its state then: offline, the commands as sent
            own = (model_responses(inst, model, rate, list(ecu.sent_log[rv.namespace]), [t for *_, t in lat])
                   if lat else np.zeros(0))
            node = session.monitor.all().get(rv.node_name)
            if node is not None and node.received > t_start:
                delays[rv.namespace] = (0.0 if int(node.values.get("status_frames_from_loop", "0")) else
                                        float(node.values.get("output_delay_mean_us", "nan")) * 1e-6)
            rows.append((rv, inst, rate, signal, lat, unsteady, k, own))
        for fps in args.fps:
            print(f"throughput: {fps:g} command frames/s offered for {args.seconds:g} s ...", flush=True)
            fps_rows.append(measure_throughput(ecu, session, fps, args.seconds))
    except RuntimeError as exc:
        print(f"valve-emulators: error: {exc}", file=sys.stderr)
        return 1
    finally:
        session.stop()
    print("\n| instance | valve | step | samples | p50 ms | p99 ms | max ms | model response from rest up / down ms "
          "| model response to these steps p50 / max ms | emulator p99 ms (latency - model, step by step) "
          "| goal: cycle + 2 ticks | mean split: model / hand-over (Python; 0: sent by the loop) / frame wait ms |")
    print("|" + "---|" * 12)
    for rv, inst, rate, signal, lat, unsteady, k, own in rows:
        cycle = inst.statuses[0].cycle_s
        goal = cycle + 2.0 / rate
        # the model's own response (a step lands mid-tick on average): per direction of the step
        response = [(kk - 0.5) / rate if kk else float("nan") for kk in k]
        if not lat:
            print(f"| {rv.namespace} | {rv.valve} | {signal} | 0 | - | - | - | {response[0] * 1e3:.2f} | - | - | "
                  f"{goal * 1e3:.1f} ms: missed (no sample) | - |")
            continue
        a = np.array([x for x, *_ in lat])
        known = np.isfinite(own)
        model_s = float(own[known].mean()) if known.any() else float("nan")
        p50, p99, mx = np.percentile(a, 50), np.percentile(a, 99), a.max()
        emulator = np.percentile((a - own)[known], 99) if known.any() else float("nan")
        ok = ("met" if emulator <= goal and not unsteady and len(a) == args.samples and known.all()
              else "missed")
        hand = delays.get(rv.namespace, float("nan"))
        wait = a.mean() - model_s - hand
        print(f"| {rv.namespace} | {rv.valve} | {signal} | {len(a)}{f' ({unsteady} unsteady)' if unsteady else ''} "
              f"| {p50 * 1e3:.2f} | {p99 * 1e3:.2f} | {mx * 1e3:.2f} | {response[0] * 1e3:.2f} / "
              f"{response[1] * 1e3:.2f} ({k[0]} / {k[1]} ticks) "
              f"| {np.median(own[known]) * 1e3:.2f} / {own[known].max() * 1e3:.2f}"
              f"{f' ({(~known).sum()} unknown)' if (~known).any() else ''} | {emulator * 1e3:.2f} "
              f"| {goal * 1e3:.1f} ms: {ok} | {model_s * 1e3:.2f} / {hand * 1e3:.2f} / "
              f"{wait * 1e3:.2f} |")
    print("\n| offered frames/s | sent frames/s | received | dropped | lost |")
    print("|---|---|---|---|---|")
    sustained = 0.0
    sender_limited = False
    for r in fps_rows:
        print(f"| {r['offered_fps']:g} | {r['achieved_fps']:.0f} | {r['received']} | {r['dropped']} | {r['lost']} |")
        if r["lost"] == 0 and r["dropped"] == 0:
            sustained = max(sustained, r["achieved_fps"])
            sender_limited |= r["achieved_fps"] < 0.95 * r["offered_fps"]
    limit = (" (the sender's limit: it could not offer more; nothing was lost at that rate)"
             if sender_limited else "")
    print(f"\nsustained without a frame lost or dropped: {sustained:.0f} command frames/s{limit}, on top of the "
          f"rig's own traffic at its DBC cycles")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
