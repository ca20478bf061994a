#!/usr/bin/env python3
"""Wall time of `valve-emulators gap` on a long trace, every catalogue candidate fitted.

Issue goal (a benchmark, not a timed test): a 60 s trace at 1 kHz with all candidates in
under 60 s wall on a 2-core machine. This builds one benchmark case of VALVE, as
`valve-emulators gap benchmark` does (same excitation, truth replay and noise), but with
train and held-out traces of SECONDS each, and times `Diagnosis.fit` on it:

    .venv/bin/python tools/gap_speed.py [--valve brake_valve] [--seconds 60] [--effect seal_leakage] [--budget 8]
                                        [--move piston_friction=35 ...] [--no-calibrate]

``--move NAME=VALUE`` moves a declared uncertain parameter in the truth (a parameter error the
calibration has to close); the time of the calibration and of the history choice are printed.

Run it on a quiet machine: it prints the wall time, not a verdict on it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from valve_emulators.gap import benchmark as bm
from valve_emulators.gap.diagnosis import Diagnosis
from valve_emulators.models import create


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--valve", default="brake_valve")
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the train and of the held-out trace")
    ap.add_argument("--effect", default="seal_leakage", help="the truth's effect ('none': a clean case)")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--budget", type=float, default=8.0, help="fit budget per candidate (s), as `gap --budget`")
    ap.add_argument("--move", action="append", default=[], metavar="NAME=VALUE",
                    help="truth: a declared uncertain parameter moved to VALUE (repeatable)")
    ap.add_argument("--no-calibrate", action="store_true", help="diagnose without the calibration step")
    ap.add_argument("--calibration-set", default="auto", choices=("auto", "declared", "identifiable", "prior"),
                    help="parameters calibration fits (as `gap --calibration-set`)")
    args = ap.parse_args()

    model = create(args.valve)
    moved = {}
    for item in args.move:
        name, _, value = item.partition("=")
        if name not in {p.name for p in model.uncertain}:
            ap.error(f"{name!r} is not a declared uncertain parameter of {args.valve}: "
                     f"{', '.join(p.name for p in model.uncertain)}")
        moved[name] = float(value)
    truth_model = model.with_parameters(moved) if moved else model
    effect = None
    if args.effect != "none":
        by_id = {e.id: e for e in bm.effects_for(model)}
        if args.effect not in by_id:
            ap.error(f"{args.valve} has no effect {args.effect!r}; one of {sorted(by_id)}")
        effect = by_id[args.effect]
    base = bm.excitation_for(model)
    bm.EXCITATIONS[args.valve] = dataclasses.replace(base, duration_s=args.seconds)
    case = bm.make_case(truth_model, 0, effect, np.random.default_rng([args.seed, 0]))
    n = len(case.train.time)
    print(f"{args.valve} at {model.default_rate_hz:g} Hz: train {n} samples "
          f"({case.train.time[-1] - case.train.time[0]:.1f} s), held-out {len(case.heldout.time)} samples; "
          f"truth {case.truth.label}" + (f" with {moved}" if moved else ""), flush=True)
    t0 = time.perf_counter()
    diag = Diagnosis(model, n_jobs=args.jobs, fit_budget_s=args.budget,
                     calibrate=not args.no_calibrate,
                     calibration_set=args.calibration_set).fit(case.train, case.heldout)
    wall = time.perf_counter() - t0
    v = diag.verdict_.to_dict()
    print(f"verdict {v['status']} {bm.predicted_label(v)} (confidence {v['confidence']}); "
          f"{len(diag.candidates_)} candidates fitted in {wall:.1f} s wall")
    t = diag.timing_
    print(f"history {diag.problem_.history}; calibration {diag.calibration_.status} "
          f"({diag.calibration_.to_dict()['evaluations']} evaluations, {t['calibration_s']:.1f} s, "
          f"parameters {_names(diag.calibration_.values or diag.calibration_.shipped)}); "
          f"baseline {t['baseline_s']:.1f} s, localisation {t['localization_s']:.1f} s, fits {t['fit_s']:.1f} s "
          f"(of them joint fits {t['joint_s']:.1f} s); "
          f"load average {os.getloadavg()[0]:.1f}")


def _names(values: dict) -> str:
    names = list(values)
    return ", ".join(names) if len(names) <= 6 else f"{len(names)}: {', '.join(names[:4])}, ..."


if __name__ == "__main__":
    main()
