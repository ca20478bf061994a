"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..models import VALVES, create
from ..params import ParameterError, parse_assignments


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("valve", help=f"valve name: {', '.join(sorted(VALVES))}")
    parser.add_argument("--params", metavar="F.yaml", help="parameter file (same format as config/<valve>.yaml)")
    parser.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                        help="override one physical parameter (repeatable), e.g. --set D4=0.0762")
    parser.add_argument("--model", metavar="VARIANT", default=None,
                        help="model variant where the valve has several (e.g. ehpv: full | reduced)")


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (a duration, a rate, a count of seconds)."""
    value = _number(text)
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number > 0")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    value = _number(text)
    if not 0.0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number >= 0")
    return value


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 1")
    return value


def _comma_list(text: str, parse: Any, example: str) -> tuple[Any, ...]:
    parts = [t.strip() for t in text.split(",") if t.strip()]
    if not parts:
        raise argparse.ArgumentTypeError(f"{text!r}: give at least one number, e.g. {example}")
    return tuple(parse(t) for t in parts)


def positive_ints(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated whole numbers >= 1 (``1,2,4``)."""
    return _comma_list(text, positive_int, "1,2")


def positive_floats(text: str) -> tuple[float, ...]:
    """argparse type: comma-separated finite numbers > 0 (``2000,4000``)."""
    return _comma_list(text, positive_float, "2000,4000")


def fail(message: str, code: int = 2) -> int:
    print(f"valve-emulators: error: {message}", file=sys.stderr)
    return code


def model_from_args(args: argparse.Namespace) -> Any:
    """The model named on the command line, or raise ParameterError/ValueError."""
    overrides = parse_assignments(args.set)
    return create(args.valve, variant=args.model, overrides=overrides, params_file=args.params)


__all__ = ["ParameterError", "add_model_arguments", "fail", "model_from_args", "non_negative_float", "positive_float",
           "positive_floats", "positive_int", "positive_ints"]
