"""``valve-emulators validate VALVE``: the model against its paper's numbers."""

from __future__ import annotations

import argparse

from .. import valves
from ..params import ParameterError
from .common import add_model_arguments, fail, model_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "validate", help="compare a valve model with its seed paper's published numbers",
        description="Compute the quantities that the valve's seed paper publishes with the model "
        "and print them beside the paper's values as a Markdown table "
        "(quantity, published, model, unit, tolerance, ok). Exit 0 if every quantity is within its tolerance, "
        "1 otherwise, 2 for unusable parameters.")
    add_model_arguments(p)
    p.set_defaults(func=run)


def _num(value: object) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def run(args: argparse.Namespace) -> int:
    try:
        model = model_from_args(args)
    except (ParameterError, ValueError) as exc:
        return fail(str(exc))
    valve = valves.get(model.name)
    module = valve.validation()
    if module is None:
        have = [v.name for v in valves.registered().values() if v.validation() is not None]
        return fail(f"{model.name} has no validation module ({valve.package}.validation: its paper's "
                    f"published numbers); valves with one: {', '.join(have)}")
    rows = module.report(model)
    print(f"{model.title}: {model.source}\n")
    print("| quantity | published | model | unit | tolerance | ok |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['quantity']} | {_num(r['published'])} | {_num(r['model'])} | {r['unit']} | {r['tolerance']} "
              f"| {'yes' if r['ok'] else 'NO'} |")
    return 0 if all(r["ok"] for r in rows) else 1
