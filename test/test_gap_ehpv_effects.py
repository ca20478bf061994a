"""The EHPV's unmodelled effects (Opdenbosch et al.) as model physics, neutral as shipped.

Pilot friction ("the friction in the pilot stage is negligible", sec. 4) and
the oil's viscosity ("temperature effects are neglected", sec. 5 and footnote
5) are parameters of the full model whose shipped values switch them off; the
gap catalogue's ``pilot_friction`` and ``temperature`` effects act through them.
"""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.gap import benchmark
from valve_emulators.gap.effects import catalogue
from valve_emulators.gap.replay import replay
from valve_emulators.models import create
from valve_emulators.valves.ehpv import validation as paper
from valve_emulators.valves.ehpv.model import X_YMP, laminar_dp, output_flow

MPA = 1.0e6


@pytest.fixture(scope="module")
def model():
    return create("ehpv")


def test_shipped_values_switch_the_effects_off_bit_for_bit(model):
    assert model.value("pilot_friction") == 0.0
    assert model.value("oil_viscosity") == model.value("laminar_reference_viscosity")
    _, u = paper.bench_scenario(model)
    u = u[:2000]  # the 994 / 1092 mA forward steps and the 600 mA step
    explicit = model.with_parameters({"pilot_friction": 0.0, "oil_viscosity": model.value("oil_viscosity")})
    np.testing.assert_array_equal(replay(model, 1000.0, u).outputs, replay(explicit, 1000.0, u).outputs)


def test_pilot_friction_widens_the_current_to_conductance_hysteresis(model):
    """A stuck pilot holds the main stage: the sec. 1 hysteresis (< 5 % as shipped) grows with the friction."""
    shipped = paper.hysteresis(model)
    assert shipped < 0.05
    with_friction = paper.hysteresis(model.with_parameters({"pilot_friction": 3.0}))
    # 2 F / (k_p + k_b) = 0.14 mm of the 1.63 mm lift at 1.5 A
    assert with_friction > shipped + 0.03


def test_thicker_oil_halves_the_laminar_conductance_and_leaves_turbulent_flow(model):
    """Transition dP ~ mu^2 at a fixed Reynolds number, so the laminar conductance goes with 1 / mu."""
    thick = model.with_parameters({"oil_viscosity": 2.0 * model.value("oil_viscosity")})
    p0, p1 = model.parameter_vector(), thick.parameter_vector()
    from valve_emulators.valves.ehpv.model import P_DPT_MAIN, P_DPT_PILOT

    assert laminar_dp(p1, P_DPT_PILOT) == pytest.approx(4.0 * laminar_dp(p0, P_DPT_PILOT))
    assert laminar_dp(p0, P_DPT_MAIN) == model.value("laminar_dp_main")
    x = model.initial_guess(model.default_inputs())
    x[X_YMP] = 0.5e-3  # main poppet lifted
    for dp, ratio in ((500.0, 0.5), (1.5 * MPA, 1.0)):
        u = np.array([1.0, 101325.0 + dp, 101325.0])
        q0 = output_flow(x, u, p0)[1]
        q1 = output_flow(x, u, p1)[1]
        assert q1 / q0 == pytest.approx(ratio, rel=0.01)


def test_warmer_oil_speeds_up_the_valve_through_the_pilot_damping(model):
    """Table 2's b_p sets Table 3's slow pole; warmer oil (less viscous) opens the valve faster."""
    warm = catalogue(["temperature"])[0].augment_model(model, {"delta_temperature": 20.0})
    assert warm.value("damping_pilot") < 0.55 * model.value("damping_pilot")

    def t63(m):
        r = paper.step_response(m, 1.092, 2.5 * MPA, 1.1 * MPA, duration=0.2)
        k = r["kv"]
        return r["time"][np.argmax(k >= 0.63 * k[-1])]

    assert t63(warm) < 0.8 * t63(model)


def test_the_benchmark_rig_drives_forward_and_reverse_flow_at_section_6_pressures(model):
    for kind in ("train", "heldout"):
        u = benchmark.excitation_inputs(model, kind, np.random.default_rng(3))
        i, pa, pb = u[:, 0], u[:, 1], u[:, 2]
        assert i.min() >= 0.0 and i.max() <= 1.55 + 1e-9 and i.max() > 1.0
        dp = pa - pb
        assert (dp > 0.1 * MPA).mean() > 0.3 and (dp < -0.1 * MPA).mean() > 0.3  # both directions
        assert np.abs(dp).max() <= 2.5 * MPA + 1.0
        # the drop falls as the valve opens (the supply restriction of the sec. 6 rig)
        assert np.abs(dp[i >= 0.95 * i.max()]).min() < np.abs(dp).max() - 0.5 * MPA
    tr = benchmark.excitation_inputs(model, "train", np.random.default_rng(3))
    ho = benchmark.excitation_inputs(model, "heldout", np.random.default_rng(4))
    assert not np.allclose(tr[:, 0], ho[:, 0])
