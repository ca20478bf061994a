"""Durations, counts and rates on the command line: a number in range or exit 2 with a message, never a run.

(``bench soak --minutes -1`` used to run nothing and print "goals: all met"; ``bench can --samples 0`` measured
no sample; ``bench node --seconds 0`` printed NaN; ``--fps abc`` and an unknown soak valve ended in a traceback.)
"""

from __future__ import annotations

import argparse

import pytest
from hypothesis import given
from hypothesis import strategies as st

from valve_emulators.cli import main
from valve_emulators.cli.common import non_negative_float, positive_float, positive_floats, positive_int, positive_ints

REFUSED = [
    (["bench", "soak", "--minutes", "-1"], "--minutes"),
    (["bench", "soak", "--minutes", "0"], "--minutes"),
    (["bench", "soak", "--sample", "nan"], "--sample"),
    (["bench", "soak", "--sweep", "--copies", "1,x"], "--copies"),
    (["bench", "soak", "--sweep", "--copies", "0"], "--copies"),
    (["bench", "soak", "--valves", "nosuch"], "unknown valve 'nosuch'"),
    (["bench", "can", "--samples", "0"], "--samples"),
    (["bench", "can", "--fps", "abc"], "--fps"),
    (["bench", "can", "--seconds", "-2"], "--seconds"),
    (["bench", "node", "--seconds", "0"], "--seconds"),
    (["bench", "node", "--seconds", "inf"], "--seconds"),
    (["bench", "node", "--warmup", "-1"], "--warmup"),
    (["demo", "--duration", "0"], "--duration"),
    (["demo", "--check", "-0.5"], "--check"),
    (["ecu", "--duration", "-2"], "--duration"),
    (["ecu", "--period", "0"], "--period"),
    (["up", "--duration", "0"], "--duration"),
    (["record", "--duration", "0"], "--duration"),
]


@pytest.mark.parametrize(("argv", "named"), REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_an_out_of_range_number_is_refused_before_anything_runs(argv, named, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert named in err and "Traceback" not in err, err


@given(st.floats(allow_nan=True, allow_infinity=True) | st.integers(-10, 10).map(float))
def test_positive_and_non_negative_floats_take_exactly_the_finite_ones_in_range(value):
    text = repr(value)
    for parse, ok in ((positive_float, 0.0 < value < float("inf")), (non_negative_float, 0.0 <= value < float("inf"))):
        if ok:
            assert parse(text) == value
        else:
            with pytest.raises(argparse.ArgumentTypeError):
                parse(text)


def test_lists_and_whole_numbers():
    assert positive_ints("1, 2,4") == (1, 2, 4) and positive_floats("2000,4e3") == (2000.0, 4000.0)
    assert positive_int("3") == 3
    for parse, text in ((positive_int, "0"), (positive_int, "1.5"), (positive_ints, ","), (positive_floats, "1,-1")):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(text)
