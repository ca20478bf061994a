"""The diagnosis as JSON, and as a report directory (Markdown + PNG plots).

``report.md`` states the verdict, how the data was split, the baseline gap,
where it lies (outputs, regimes, worst windows, frequency bands, the
gain/lag/offset signature) and the ranked candidates; the plots are

* ``traces.png``: measured vs baseline vs the chosen (or nearest) effect on the
  held-out data, and the residuals;
* ``regimes.png``: the share of the baseline's squared residual in each
  operating regime next to the share of time spent there;
* ``ranking.png``: every candidate's held-out reduction, ranked by score;
* ``bands.png``: the residual's power in decade frequency bands.

Plots use matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .diagnosis import Diagnosis
from .verdict import MIN_REDUCTION


def clean(obj: Any) -> Any:
    """``obj`` with numpy scalars as Python numbers and non-finite floats as None (valid JSON)."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def write_json(diag: Diagnosis, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(clean(diag.to_dict()), indent=2) + "\n")
    return path


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.1f} %"


def _num(x: float | None, digits: int = 4) -> str:
    return "-" if x is None else f"{x:.{digits}g}"


def _chosen(diag: Diagnosis):  # noqa: ANN202 - a Fit or None
    v = diag.verdict_
    want = v.effect if v.status == "explained" else (v.nearest or {}).get("effect")
    if want is None:
        return None
    want_ids = want if isinstance(want, list) else [want]
    for f in diag.candidates_:
        if f.status == "fitted" and f.candidate.ids == want_ids:
            return f
    return None


def write_report(diag: Diagnosis, directory: str | Path) -> list[Path]:
    """Write ``report.md`` and the PNG plots into ``directory``; returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    doc = clean(diag.to_dict())
    pb = diag.problem_
    files: list[Path] = []
    chosen = _chosen(diag)

    # -- traces ----------------------------------------------------------------------
    blocks = pb.heldout
    fig, axes = plt.subplots(2 * len(pb.signals), 1, figsize=(11, 3.2 * 2 * len(pb.signals)), squeeze=False)
    for si, (s, col) in enumerate(zip(pb.signals, pb.signal_columns)):
        ax, axr = axes[2 * si, 0], axes[2 * si + 1, 0]
        for b in blocks:
            i = pb.index(b.recording)
            t = b.recording.time[b.start:b.stop]
            meas = b.recording.measured[s][b.start:b.stop]
            base = pb.baseline[i].outputs[b.start:b.stop, col]
            ax.plot(t, meas, color="0.35", lw=0.8, label="measured")
            ax.plot(t, base, color="tab:blue", lw=1.0, label="baseline model")
            axr.plot(t, meas - base, color="tab:blue", lw=0.8, label="measured - baseline")
            if chosen is not None and i in chosen.outputs:
                aug = chosen.outputs[i][b.start:b.stop, col]
                ax.plot(t, aug, color="tab:orange", lw=1.0, ls="--", label=f"with {chosen.label}")
                axr.plot(t, meas - aug, color="tab:orange", lw=0.8, label=f"measured - with {chosen.label}")
        unit = next(sig.unit for sig in pb.model.outputs if sig.name == s)
        ax.set_ylabel(f"{s} [{unit}]")
        axr.set_ylabel(f"residual [{unit}]")
        ax.set_title(f"held-out data: {s}")
        ax.legend(loc="best", fontsize=8)
        axr.legend(loc="best", fontsize=8)
        axr.set_xlabel("time [s]")
    fig.tight_layout()
    files.append(out / "traces.png")
    fig.savefig(files[-1], dpi=90)
    plt.close(fig)

    # -- regimes -----------------------------------------------------------------------
    regs = [d for d in doc["localization"] if d["kind"] == "regime"]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    x = np.arange(len(regs))
    ax.bar(x - 0.2, [r["share"] for r in regs], 0.4, label="share of squared residual")
    ax.bar(x + 0.2, [r["time_fraction"] for r in regs], 0.4, label="share of time", color="0.6")
    ax.set_xticks(x, [r["regime"] for r in regs])
    ax.set_ylim(0, 1)
    ax.set_title("where the baseline departs: operating regimes (model's own modes)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    files.append(out / "regimes.png")
    fig.savefig(files[-1], dpi=90)
    plt.close(fig)

    # -- ranking -------------------------------------------------------------------------
    cands = [c for c in doc["candidates"] if c["status"] == "fitted"]
    fig, ax = plt.subplots(figsize=(8, 0.35 * len(cands) + 1.5))
    y = np.arange(len(cands))[::-1]
    red = [max(c["heldout_reduction"] or 0.0, -0.5) for c in cands]
    colors = ["tab:green" if (c["score"] or -1) > 0 and (c["heldout_reduction"] or 0) >= MIN_REDUCTION else "0.6"
              for c in cands]
    ax.barh(y, red, color=colors)
    ax.axvline(MIN_REDUCTION, color="k", ls=":", lw=0.8)
    ax.set_yticks(y, [c["label"] for c in cands], fontsize=8)
    ax.set_xlim(-0.5, 1.0)
    ax.set_xlabel("held-out reduction of the excess gap (ranked by score, best on top)")
    fig.tight_layout()
    files.append(out / "ranking.png")
    fig.savefig(files[-1], dpi=90)
    plt.close(fig)

    # -- bands ----------------------------------------------------------------------------
    bands = [d for d in doc["localization"] if d["kind"] == "band"]
    if bands:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for s in pb.signals:
            bs = [b for b in bands if b["signal"] == s]
            ax.bar([f"{b['f_low']:g}-{b['f_high']:g} Hz" for b in bs], [b["share"] for b in bs], alpha=0.7, label=s)
        ax.set_ylabel("share of residual power")
        ax.set_title("residual by frequency band")
        ax.legend(fontsize=8)
        fig.tight_layout()
        files.append(out / "bands.png")
        fig.savefig(files[-1], dpi=90)
        plt.close(fig)

    # -- markdown -----------------------------------------------------------------------
    v = doc["verdict"]
    lines = [f"# Sim-to-real gap: {doc['valve']}", "", f"Model: {doc['model']['title']} ({doc['model']['source']}), "
             f"{doc['model']['rate_hz']:g} Hz.", "", "## Verdict", ""]
    if v["status"] == "explained":
        eff = v["effect"] if isinstance(v["effect"], str) else " + ".join(v["effect"])
        lines.append(f"**explained** by `{eff}` ({v['confidence']} confidence): {v['reason']}.")
        params = v["params"] if isinstance(v["params"], list) else [v["params"]]
        unc = v["uncertainty"] if isinstance(v["uncertainty"], list) else [v["uncertainty"] or {}]
        for p, u in zip(params, unc):
            for k, val in p.items():
                pm = f" +/- {_num((u or {}).get(k), 2)}" if (u or {}).get(k) is not None else ""
                lines.append(f"- {k} = {_num(val)}{pm}")
        if v["ambiguous_with"]:
            lines.append(f"- nearly as good: {', '.join(v['ambiguous_with'])}")
        if v.get("absorbed_by_calibration"):
            lines.append(f"- not named, the calibration does what it did beside the effect on the shipped model: "
                         f"{', '.join(v['absorbed_by_calibration'])}")
    elif v["status"] == "parameter_error":
        lines.append(f"**parameter_error** ({v['confidence']} confidence): {v['reason']}.")
        for p in doc["calibration"]["parameters"]:
            pm = f" +/- {_num(p['uncertainty'], 2)}" if p.get("uncertainty") is not None else ""
            lines.append(f"- {p['name']} = {_num(p['fitted'])}{pm} {p['unit']} (shipped {_num(p['shipped'])})")
    else:
        lines.append(f"**{v['status']}**: {v['reason']}.")
        if v.get("nearest"):
            lines.append(f"- nearest candidate: `{v['nearest']['effect']}` "
                         f"(held-out reduction {_pct(v['nearest']['heldout_reduction'])}); not an attribution")
    if v.get("parameter_share") is not None:
        lines += ["", "Split of the shipped model's held-out excess gap: parameter error (closed by calibration) "
                  f"{_pct(v['parameter_share'])}, missing physics (closed by the named effect beyond it) "
                  f"{_pct(v['missing_physics_share'])}, unexplained {_pct(v['unexplained_share'])}."]
    sig = doc.get("signatures", {})
    lats = [lat for lat in sig.get("lattices", []) if lat["holds"]]
    offs = sig.get("rest_offsets", [])
    if lats or offs:
        lines += ["", "## Model-free evidence", ""]
    if offs:
        lines += ["Readings where the valve sits at a stop (its reference checked against parameter error, input "
                  "nudges and the catalogue's physics; a sensor's zero offset when named):", "",
                  "| signal | reference | spread | offset, train (windows) | offset, held-out (windows) | named |",
                  "|---|---|---|---|---|---|"]
        for o in offs:
            held = (f"{_num(o['offset_heldout'])} ({o['windows_heldout']})" if o["offset_heldout"] is not None
                    else "-")
            lines.append(f"| {o['signal']} | {_num(o['reference'])} | {_pct(o['spread'])} | {_num(o['offset'])} "
                         f"({o['windows']}) | {held} | {'yes' if o['material'] else 'no'} |")
    if lats:
        lines += [""] if offs else []
        lines += ["Readings on a lattice (a quantised sensor or bus signal, found in the data, not fitted; named "
                  "when its error, step / sqrt 12, exceeds the noise floor):", "",
                  "| signal | step | levels | on it (train / held-out) | step / sqrt 12 | noise floor | named |",
                  "|---|---|---|---|---|---|---|"]
        for lat in lats:
            held = _pct(lat["share_heldout"]) if lat["share_heldout"] is not None else "-"
            lines.append(f"| {lat['signal']} | {_num(lat['step'])} | {lat['levels']} | {_pct(lat['share_train'])} / "
                         f"{held} | {_num(lat['quantisation_rms'])} | {_num(lat['noise'])} | "
                         f"{'yes' if lat['material'] else 'no'} |")
    base = doc["baseline"]
    hist = doc["history"]
    cal = doc["calibration"]
    lines += ["", "## History", "",
              f"The traces are replayed from history `{hist['used']}` (chosen on the training data, applied the "
              f"same way to the held-out data; lead-in {hist['lead_in_s']:g} s, not scored).", ""]
    if hist["candidates"]:
        lines += ["| history | training SSE |", "|---|---|"]
        for h in hist["candidates"]:
            lines.append(f"| {h['kind']} | {'same as rest' if h['train_sse'] is None else _num(h['train_sse'])} |")
    burn = hist.get("burn_in")
    if burn:
        lines += ["", "Unscored burn-in: the ticks before the model provably forgets where it started (replays of "
                  "the recording's inputs from states spanning where it may have been agree after it):", "",
                  "| recording | burn-in [s] | forgets within the cap | cap [s] | start states | "
                  "memory left [noise floors, windowed RMS] |", "|---|---|---|---|---|---|"]
        for r in burn["recordings"]:
            mem = "-" if r["memory_noise_rms"] is None else f"{r['memory_noise_rms']:.2f}"
            lines.append(f"| {r['recording']} | {r['burn_in_s']:.3g} | {'yes' if r['forgets'] else 'no'} | "
                         f"{r['cap_s']:.3g} | {r['start_states']} | {mem} |")
    lines += ["", "## Calibration", "", f"**{cal['status']}**: {cal['reason']}.", ""]
    sel = cal.get("selection") or {}
    if sel.get("set") == "identifiable":
        lines += [f"Parameters chosen by their sensitivity ({sel.get('pool', 0)} in the pool, "
                  f"{sel.get('replays', 0)} replays of {sel.get('window_s', 0):g} s): {sel.get('reason', '')}"
                  + ("; the declared set is used instead." if sel.get("fallback") else "."), ""]
    if sel.get("set") == "prior":
        cost = sel.get("cost") or {}
        lines += [f"Every parameter of the pool ({sel.get('pool', 0)}) fitted at once, each with a Gaussian prior "
                  f"around its shipped value (sd {_pct(sel.get('prior_sd'))} of an undeclared value, "
                  f"{sel.get('declared_prior_sd', 0):g} of a declared one's range): {_num(sel.get('dof'), 3)} "
                  f"effective parameters, {sel.get('iterations', 0)} Jacobians; training cost "
                  f"{_num(cost.get('start'), 3)} -> data {_num(cost.get('data'), 3)} + prior "
                  f"{_num(cost.get('prior'), 3)}. Effects are also fitted jointly with the whole pool "
                  "(candidates `fitted_on: jointly`).", ""]
    if cal["parameters"]:
        lines += ["| parameter | unit | bounds | shipped | fitted | 1 sigma | source |",
                  "|---|---|---|---|---|---|---|"]
        for p in cal["parameters"]:
            lines.append(f"| {p['name']} | {p['unit']} | {_num(p['bounds'][0])} .. {_num(p['bounds'][1])} | "
                         f"{_num(p['shipped'])} | {_num(p['fitted'])} | {_num(p['uncertainty'], 2)} | {p['source']} |")
        lines += ["", f"Held-out excess gap removed by calibration: {_pct(cal['heldout_reduction'])} "
                  f"(score {_num(cal['score'], 4)}, {cal['evaluations']} evaluations, {cal['seconds']:.1f} s)."]
    lines += ["", "## Data", "", doc["data"]["split"], ""]
    for name, notes in doc["data"]["notes"].items():
        if notes:
            lines.append(f"- {name}: " + "; ".join(notes))
    lines += ["", "## Baseline", "", "| output | range | noise floor | train gap | held-out gap | held-out excess |",
              "|---|---|---|---|---|---|"]
    for tr, ho in zip(base["train"]["signals"], base["heldout"]["signals"]):
        lines.append(f"| {tr['signal']} | {_num(tr['range'])} | {_num(tr['noise'])} | {_pct(tr['gap'])} | "
                     f"{_pct(ho['gap'])} | {_pct(ho['excess_gap'])} |")
    if base.get("calibrated"):
        for tr, ho in zip(base["calibrated"]["train"]["signals"], base["calibrated"]["heldout"]["signals"]):
            lines.append(f"| {tr['signal']} (calibrated) | {_num(tr['range'])} | {_num(tr['noise'])} | "
                         f"{_pct(tr['gap'])} | {_pct(ho['gap'])} | {_pct(ho['excess_gap'])} |")
    lines += ["", "Gap = RMS residual / output range (NRMSE); excess = the part above the noise floor.", "",
              "## Where the model departs", "", "| regime | share of residual | share of time |", "|---|---|---|"]
    for r in regs:
        lines.append(f"| {r['regime']} | {_pct(r['share'])} | {_pct(r['time_fraction'])} |")
    wins = [d for d in doc["localization"] if d["kind"] == "window"]
    if wins:
        lines += ["", "Worst windows:", ""]
        for w in wins:
            lines.append(f"- {w['recording']} ({w['role']}) {w['t_start']:.2f}-{w['t_end']:.2f} s: "
                         f"{_pct(w['share'])} of the residual, mostly {w['regime']}, worst in {w['signal']}")
    for sgn in (d for d in doc["localization"] if d["kind"] == "signature"):
        lines.append(f"- signature of {sgn['signal']}: gain error {_pct(sgn['gain_error'])}, lag "
                     f"{1000 * sgn['lag_s']:.1f} ms, offset {_num(sgn['offset'])} "
                     f"(explains {_pct(sgn['explained_share'])} of the residual)")
    lines += ["", "![regimes](regimes.png)", "", "![bands](bands.png)" if bands else "", "",
              "## Candidates", "",
              "Held-out reduction against the baseline the candidates were fitted on (the calibrated model when "
              "calibration was accepted) and, beside it, against the shipped model.", "",
              "| rank | effect | params | train gap | held-out gap | held-out reduction | vs shipped | score |",
              "|---|---|---|---|---|---|---|---|"]
    for k, c in enumerate(doc["candidates"], 1):
        if c["status"] != "fitted":
            lines.append(f"| {k} | {c['label']} | failed: {c['message']} | | | | | |")
            continue
        params = c["params"] if isinstance(c["params"], list) else [c["params"]]
        ptxt = ", ".join(f"{kk}={_num(vv, 3)}" for p in params for kk, vv in p.items())
        lines.append(f"| {k} | {c['label']} | {ptxt} | {_pct(c['train_gap'])} | {_pct(c['heldout_gap'])} | "
                     f"{_pct(c['heldout_reduction'])} | {_pct(c['heldout_reduction_shipped'])} | "
                     f"{_num(c['score'], 4)} |")
    if doc["skipped"]:
        lines += ["", "Not applicable to this model: " + "; ".join(f"{s['effect']} ({s['reason']})"
                                                                   for s in doc["skipped"])]
    lines += ["", "![ranking](ranking.png)", "", "![traces](traces.png)", "",
              f"Fitted in {doc['timing']['total_s']:.1f} s wall ({doc['timing']['n_jobs']} threads)."]
    files.append(out / "report.md")
    files[-1].write_text("\n".join(lines) + "\n")
    return files
