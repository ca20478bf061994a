"""Shared laws added for the EHPV: stiction-capable friction, check-valve flow, lookup tables."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from valve_emulators.physics.friction import lugre_bristle_rate, lugre_force
from valve_emulators.physics.orifice import check_valve_flow, signed_sqrt
from valve_emulators.physics.tables import interp1, interp2

SIGMA0, SIGMA1, MASS, FS = 1.0e6, 300.0, 0.03, 20.0


def _slide(force, t_end=0.2):
    def f(t, x):
        v, z = x[1], x[2]
        zr = lugre_bristle_rate(v, z, FS, FS, 1e-3, SIGMA0, 1e-6)
        return [v, (force - lugre_force(v, z, zr, SIGMA0, SIGMA1, 0.0)) / MASS, zr]
    return solve_ivp(f, (0.0, t_end), [0.0, 0.0, 0.0], method="Radau", rtol=1e-8, atol=1e-12).y[:, -1]


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_lugre_sticks_below_the_breakaway_force():
    """At 80 % of the breakaway force: a presliding displacement (~40 um), then no creep."""
    x1 = _slide(0.8 * FS, 0.1)
    x2 = _slide(0.8 * FS, 0.5)
    assert abs(x2[0]) < 1e-4
    assert abs(x2[0] - x1[0]) < 1e-9
    assert abs(x2[1]) < 1e-9
    assert x2[2] * SIGMA0 == pytest.approx(0.8 * FS, rel=1e-6)  # the bristles carry the load


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_lugre_slides_above_the_breakaway_force():
    x = _slide(1.2 * FS)
    assert x[1] > 0.5 * (0.2 * FS / MASS) * 0.2  # accelerates at about (F - F_S) / m
    assert x[0] > 1e-3


def test_check_valve_flow_is_one_way_and_exact_above_its_band():
    kv, dpt, dpo = 1e-8, 1e4, 5e3
    assert check_valve_flow(kv, -1e5, dpt, dpo) == 0.0
    assert check_valve_flow(kv, 0.0, dpt, dpo) == 0.0
    assert check_valve_flow(kv, 2e6, dpt, dpo) == kv * math.sqrt(2e6)  # eq. 10
    dps = np.linspace(-2e4, 2e4, 4001)
    q = np.array([check_valve_flow(kv, d, dpt, dpo) for d in dps])
    assert np.all(np.diff(q) >= 0.0)
    assert np.max(np.abs(np.diff(q))) < 1e-2 * kv * math.sqrt(dpt)  # continuous: no jump at 0
    assert check_valve_flow(kv, dpo, dpt, dpo) == kv * signed_sqrt(dpo, dpt)


def test_tables_interpolate_and_hold_their_ends():
    xs = np.array([0.0, 1.0, 3.0])
    ys = np.array([0.0, 2.0, 4.0])
    assert interp1(xs, ys, 2.0) == 3.0
    assert interp1(xs, ys, -1.0) == 0.0 and interp1(xs, ys, 9.0) == 4.0
    z = np.array([0.0, 1.0, 10.0, 11.0])  # z(x, y) = 10 x + y on x, y in {0, 1}
    assert interp2(np.array([0.0, 1.0]), np.array([0.0, 1.0]), z, 0.5, 0.25) == 5.25
