"""``valve-emulators gap VALVE TRAIN``: where the model departs from a measured trace, and why.

``valve-emulators gap benchmark``: the diagnosis checked blind on generated
cases with withheld effects. Exit codes: 0 whatever the verdict, 2 for
unusable input (missing columns, NaN-ridden data, too short to split).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..params import ParameterError
from .common import add_model_arguments, fail, model_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "gap",
        help="diagnose the sim-to-real gap of a measured trace (or: gap benchmark)",
        description="Replay the measured inputs of TRAIN (CSV in the simulate format with the measured outputs under "
        "the output names, a rosbag2 MCAP/sqlite3 recording of the valve's topics, or a CAN log (candump -L .log, "
        ".asc, .blf) decoded with the DBC) through the model, locate "
        "where the model departs (outputs, operating regimes, time windows, frequency bands), fit every candidate "
        "unmodelled effect on training data and score it on held-out data, and give an honest verdict. "
        "'valve-emulators gap benchmark' runs the blind benchmark instead.",
    )
    add_model_arguments(p)
    p.add_argument("train", nargs="?", metavar="TRAIN",
                   help="training trace (.csv, .mcap, .db3, a rosbag2 directory, or a CAN log .log/.asc/.blf)")
    p.add_argument("--heldout", metavar="HELDOUT", help="held-out trace (default: split TRAIN into contiguous blocks)")
    p.add_argument("--effects", metavar="A,B", help="candidate effect ids (default: the whole catalogue)")
    p.add_argument("--json", metavar="OUT.json", help="write the result as JSON (schema in docs/gap.md)")
    p.add_argument("--report", metavar="DIR", help="write report.md and PNG plots into DIR")
    p.add_argument("--jobs", type=int, default=2, help="candidates fitted in parallel (default 2)")
    p.add_argument("--budget", type=float, default=8.0, metavar="S",
                   help="seconds of training data a simulating candidate is fitted on (default 8)")
    p.add_argument("--train-fraction", type=float, default=0.6, help="share of TRAIN used for training when split")
    p.add_argument("--no-pairs", action="store_true", help="do not try pairs of effects")
    p.add_argument("--no-calibrate", action="store_true",
                   help="do not calibrate the model's uncertain parameters before fitting effects")
    p.add_argument("--calibration-set", default="auto", choices=("auto", "declared", "identifiable", "prior"),
                   help="parameters calibration fits: auto = the valve's own choice (default; prior for the servo "
                   "and brake valves, declared for the EHPV and EPVA, docs/gap.md); declared = the model's uncertain "
                   "declarations; "
                   "identifiable = chosen on the training data by their sensitivity from every physical parameter "
                   "with a plausible range; prior = every such parameter at once, each with a prior on its "
                   "value (also benchmark --perturbed)")
    p.add_argument("--history", default="auto", choices=("auto", "rest", "from_below", "from_above", "from_full"),
                   help="state the traces start from: auto = chosen on the training data (default); rest = settled "
                   "at the first row")
    p.add_argument("--no-burn-in", action="store_true",
                   help="score every recording from its first row (default: not before the model provably forgets "
                   "where it started)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    # benchmark options
    p.add_argument("--valve", dest="bench_valves", action="append", default=None,
                   help="benchmark: valve to generate cases for (repeatable; default every registered valve)")
    p.add_argument("--cases", type=int, default=None,
                   help="benchmark: cases per valve (default 12; 24 with --perturbed)")
    p.add_argument("--seed", type=int, default=0, help="benchmark: random seed (default 0)")
    p.add_argument("--outside", type=int, default=0,
                   help="benchmark: extra cases per valve whose truth is an effect outside the catalogue")
    p.add_argument("--perturbed", action="store_true",
                   help="benchmark: truths that are not the model (every parameter and regularisation drawn, "
                        "stepped finer, starting mid-history; 0, 1 or 2 effects or one outside the catalogue)")
    p.add_argument("--oracle", action="store_true",
                   help="benchmark --perturbed: diagnose with the truth's own parameter values (what no bench "
                        "engineer knows): an upper bound for what calibration could reach on these data")
    p.add_argument("--sigma", metavar="LO,HI", default=None,
                   help="benchmark --perturbed: range of the per-case log-normal parameter sigma (default 0.05,0.15)")
    p.add_argument("--can-mapping", metavar="BRIDGE.yaml",
                   help="CAN log input: the bridge mapping (and its DBC) to decode it with (default: the shipped one)")
    p.add_argument("--can-namespace", metavar="NS",
                   help="CAN log input: the valve instance (default: the one of this valve type in the log)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.valve == "benchmark":
        return _benchmark(args)
    from ..gap import Diagnosis, GapInputError, catalogue, load
    from ..gap.report import write_json, write_report

    if args.train is None:
        return fail("gap needs a TRAIN trace: valve-emulators gap VALVE TRAIN [--heldout HELDOUT]")
    try:
        model = model_from_args(args)
    except (ParameterError, ValueError) as exc:
        return fail(str(exc))
    try:
        effects = catalogue([e.strip() for e in args.effects.split(",") if e.strip()]) if args.effects else None
    except ValueError as exc:
        return fail(str(exc))
    if not 0.1 <= args.train_fraction <= 0.9:
        return fail("--train-fraction must be between 0.1 and 0.9")
    try:
        can = {"can_mapping": args.can_mapping, "can_namespace": args.can_namespace}
        train = load(args.train, model, **can)
        heldout = load(args.heldout, model, **can) if args.heldout else None
        diag = Diagnosis(model, effects, n_jobs=max(1, args.jobs), fit_budget_s=args.budget, pairs=not args.no_pairs,
                         train_fraction=args.train_fraction, progress=not args.quiet,
                         calibrate=not args.no_calibrate, history=args.history,
                         calibration_set=args.calibration_set, burn_in=not args.no_burn_in).fit(train, heldout)
    except GapInputError as exc:
        return fail(str(exc))
    v = diag.verdict_
    base = diag.baseline_["heldout"]
    print(f"{model.name}: {diag.split_}")
    print(f"history: {diag.problem_.history} (chosen on the training data)" if args.history == "auto"
          else f"history: {diag.problem_.history}")
    if diag.burn_in_ is not None:
        bi = diag.burn_in_
        print("burn-in (not scored): " + "; ".join(
            f"{n} {s:.3g} s" + ("" if f else " (does not forget within its cap: none)")
            for n, s, f in zip(bi.names, bi.seconds, bi.forgets)))
    print(f"baseline held-out gap {base.gap:.2%} of range (excess over noise {base.excess_gap:.2%})")
    print(f"calibration {diag.calibration_.status}: {diag.calibration_.reason}")
    for ev in diag.evidence_:
        if ev.holds:
            print(f"in the data ({ev.effect}, {'named' if ev.material else 'within the noise: not named'}): "
                  f"{ev.describe()}")
    for loc in diag.localization_:
        if loc["kind"] == "regime":
            print(f"  {loc['regime']:>12s}: {loc['share']:6.1%} of the residual in "
                  f"{loc['time_fraction']:6.1%} of the time")
    print(f"{'candidate':44s} {'train gap':>10s} {'held-out':>10s} {'reduction':>10s} {'score':>9s}")
    for f in diag.candidates_:
        if f.status != "fitted":
            print(f"{f.label:44s} failed: {f.message}")
            continue
        red = "-" if f.heldout_reduction is None else f"{f.heldout_reduction:.1%}"
        print(f"{f.label:44s} {f.train.gap:10.3%} {f.heldout.gap:10.3%} {red:>10s} {f.score:9.1f}")
    if v.status == "explained":
        eff = v.effect if isinstance(v.effect, str) else " + ".join(v.effect)
        red = "-" if v.heldout_reduction is None else f"{v.heldout_reduction:.1%}"
        print(f"verdict: explained by {eff} ({v.confidence} confidence), held-out reduction {red}: {v.params}")
    else:
        print(f"verdict: {v.status}: {v.reason}")
    if v.parameter_share is not None:
        print(f"held-out excess gap: parameter error {v.parameter_share:.1%}, missing physics "
              f"{v.missing_physics_share:.1%}, unexplained {v.unexplained_share:.1%}")
    if args.json:
        print(f"wrote {write_json(diag, args.json)}")
    if args.report:
        files = write_report(diag, args.report)
        print(f"wrote {files[-1]} and {len(files) - 1} plot(s)")
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    from ..gap import benchmark
    from ..models import VALVES

    valves = args.bench_valves or sorted(VALVES)
    unknown = [v for v in valves if v not in VALVES]
    if unknown:
        return fail(f"unknown valve(s) {', '.join(unknown)}; valid: {', '.join(sorted(VALVES))}")
    n_cases = args.cases if args.cases is not None else (24 if args.perturbed else 12)
    if n_cases < 1:
        return fail("--cases must be at least 1")
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    if args.oracle and not args.perturbed:
        return fail("--oracle is for benchmark --perturbed (the default benchmark's truths are the shipped model)")
    if args.perturbed:
        if args.outside:
            return fail("--outside is for the default benchmark; --perturbed has its own out-of-catalogue cases")
        from ..gap.truths import SIGMA

        sigma = SIGMA
        if args.sigma is not None:
            try:
                lo, hi = (float(x) for x in args.sigma.split(","))
            except ValueError:
                return fail(f"--sigma {args.sigma!r}: give LO,HI, e.g. 0.05,0.15")
            if not 0.0 <= lo <= hi <= 1.0:
                return fail(f"--sigma {args.sigma!r}: need 0 <= LO <= HI <= 1")
            sigma = (lo, hi)
        pres = benchmark.run_perturbed(valves, n_cases, args.seed, n_jobs=max(1, args.jobs), sigma=sigma, log=log,
                                       calibration_set=args.calibration_set, oracle=args.oracle)
        print(f"valve-emulators gap benchmark --perturbed {' '.join('--valve ' + v for v in valves)} "
              f"--cases {n_cases} --seed {args.seed}" + (f" --sigma {args.sigma}" if args.sigma else "")
              + (f" --calibration-set {args.calibration_set}" if args.calibration_set != "auto" else "")
              + (" --oracle" if args.oracle else ""))
        print()
        print(pres.table())
        return _write_benchmark_json(pres, args.json)
    res = benchmark.run(valves, n_cases, args.seed, n_jobs=max(1, args.jobs), outside=max(0, args.outside), log=log,
                        calibration_set=args.calibration_set)
    print(f"valve-emulators gap benchmark {' '.join('--valve ' + v for v in valves)} --cases {n_cases} "
          f"--seed {args.seed}" + (f" --outside {args.outside}" if args.outside else "")
          + (f" --calibration-set {args.calibration_set}" if args.calibration_set != "auto" else ""))
    print()
    print(res.table())
    return _write_benchmark_json(res, args.json)


def _write_benchmark_json(result: object, path: str | None) -> int:
    """``--json`` of the benchmark: every case and the summary (``to_dict``)."""
    if path:
        import json

        Path(path).write_text(json.dumps(result.to_dict(), indent=1, default=float) + "\n")
        print(f"wrote {path}")
    return 0
