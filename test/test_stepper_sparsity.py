"""Sparse (column-grouped) Jacobians: the pattern holds, the numbers are the same to the bit, a miss falls back."""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.demo import scripts
from valve_emulators.models import VALVES, create
from valve_emulators.stepper import FixedRateStepper
from valve_emulators.stepper import trbdf2 as t
from valve_emulators.stepper.sparsity import colour, pack, pattern

SCRIPTS = scripts()  # valve -> its package's demo script

DEMO_VALVES = sorted(v for v in VALVES if v in SCRIPTS)


def _inputs(model, valve: str, time: float) -> np.ndarray:
    commands = SCRIPTS[valve].commands(time % SCRIPTS[valve].duration)
    u = model.default_inputs().copy()
    for k, name in enumerate(model.input_names()):
        if name in commands:
            u[k] = commands[name]
    return u


def _demo(stepper: FixedRateStepper, model, valve: str, seconds: float, every: int = 0) -> list[np.ndarray]:
    """Tick through the valve's demo script; every ``every``-th state (and its inputs) kept."""
    kept = []
    for k in range(int(round(seconds * stepper.rate_hz))):
        u = _inputs(model, valve, stepper.time)
        stepper.advance(stepper.time + stepper.dt, u)
        if every and k % every == 0:
            kept.append((stepper.state.copy(), u))
    return kept


@pytest.mark.slow
@pytest.mark.parametrize("valve", DEMO_VALVES)
def test_the_probes_pattern_holds_every_dependence_seen_along_the_valves_demo(valve):
    model = create(valve)
    stepper = FixedRateStepper(model, model.default_rate_hz)
    rhs, p, scale = stepper._k.rhs, model.parameter_vector(), model.state_scales()
    seen = pattern(model, rhs, p)
    n = len(model.states)
    f0, f1 = np.zeros(n), np.zeros(n)
    missed = set()
    for x, u in _demo(stepper, model, valve, SCRIPTS[valve].duration, every=19):
        rhs(0.0, x, u, p, f0)
        for j in range(n):
            xj = x.copy()
            xj[j] += 1.5e-8 * max(abs(x[j]), scale[j])
            rhs(0.0, xj, u, p, f1)
            missed |= {(model.states[i].name, model.states[j].name) for i in np.nonzero((f1 != f0) & ~seen[:, j])[0]}
    assert not missed, f"{valve}: d f_i / d x_j outside the pattern: {sorted(missed)}"
    colours = colour(seen)
    for c in set(colours.tolist()):
        cols = np.nonzero(colours == c)[0]
        assert seen[:, cols].sum(axis=1).max() <= 1, "two columns of one group share a row"


@pytest.mark.parametrize("valve", DEMO_VALVES)
def test_grouped_jacobians_give_the_same_states_to_the_bit_with_fewer_right_hand_sides(valve):
    model = create(valve)
    seconds = min(SCRIPTS[valve].duration, 12.0)
    dense = FixedRateStepper(model, model.default_rate_hz)
    grouped = FixedRateStepper(model, model.default_rate_hz)
    groups = grouped.use_column_groups()
    _demo(dense, model, valve, seconds)
    _demo(grouped, model, valve, seconds)
    assert np.array_equal(dense.state, grouped.state)
    a, b = dense.stats(), grouped.stats()
    assert (a.accepted, a.rejected, a.jacobians) == (b.accepted, b.rejected, b.jacobians)
    assert b.pattern_misses == 0
    if groups:
        assert b.rhs_evaluations < a.rhs_evaluations
    if valve == "epva":
        assert 0 < groups <= 8 < len(model.states)  # 17 states, 7 groups


def test_a_dependence_outside_the_pattern_turns_grouping_off_within_a_check():
    model = create("epva")
    st = FixedRateStepper(model, model.default_rate_hz)
    n = len(model.states)
    seen = pattern(model, st._k.rhs, model.parameter_vector())
    i, j = next((i, j) for i, j in zip(*np.nonzero(seen)) if i != j)  # forget one off-diagonal dependence
    seen[i, j] = False
    groups, rows = pack(seen)
    st.use_column_groups()
    st._ws.work[t.GROUP_ROW:] = rows
    st._ctl[t.CTL_NGROUPS] = groups
    _demo(st, model, "epva", 8.0)
    assert st.stats().jacobians > t.JAC_CHECK_EVERY
    assert st.stats().pattern_misses == 1 and st._ctl[t.CTL_NGROUPS] == 0 and st.jacobian_groups == n
