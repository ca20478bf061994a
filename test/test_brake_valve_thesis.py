"""The foot brake valve against Brubaker (2015), chapter IV, not against itself."""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators.models import create
from valve_emulators.valves.brake_valve import validation as thesis


@pytest.fixture(scope="module")
def model():
    return create("brake_valve")


@pytest.fixture(scope="module")
def sine(model):
    return {w: thesis.sine_experiment(model, w) for w in thesis.PUBLISHED_PEAK_PSIG}


@pytest.mark.parametrize("omega", sorted(thesis.PUBLISHED_PEAK_PSIG))
def test_peak_delivery_pressure_matches_eqs_4_1_to_4_3_within_5_percent(sine, omega):
    published = thesis.PUBLISHED_PEAK_PSIG[omega]
    peak = sine[omega].peak_psig
    assert abs(peak - published) <= 0.05 * published, f"{peak:.2f} psig vs {published} psig at {omega} rad/s"


def test_peak_lags_the_input_by_0_14_s_at_4_rad_s_within_0_04_s(sine):
    lag = sine[4.0].lag_s
    assert abs(lag - thesis.PUBLISHED_LAG_S[4.0]) <= thesis.LAG_TOLERANCE_S, f"lag {lag:.3f} s"


def test_every_cycle_after_the_ramp_repeats_the_peak(sine):
    """The published peak is not a transient: each full cycle tops out alike."""
    for res in sine.values():
        assert res.cycle_peaks_psig.size >= 3
        assert np.ptp(res.cycle_peaks_psig[1:]) < 0.5


def test_gain_falls_with_frequency_as_in_the_thesis(sine):
    """Eqs. 4.1-4.3: 403, 338, 247 psi/in at 4, 8, 20 rad/s."""
    peaks = [sine[w].peak_psig for w in (4.0, 8.0, 20.0)]
    assert peaks[0] > peaks[1] > peaks[2]


@pytest.fixture(scope="module")
def semi_static(model):
    return thesis.semi_static(model)


def test_semi_static_zero_pressure_at_rest(semi_static):
    at_rest = semi_static.travel < 0.05 * thesis.INCH
    assert np.abs(semi_static.delivery_psig[at_rest]).max() < 0.01


def test_semi_static_apply_rises_monotonically_to_supply_pressure(semi_static, model):
    apply = semi_static.applying
    p = semi_static.delivery_psig[apply]
    assert np.diff(p).min() > -0.01, "pressure fell while the plunger moved in"
    supply_psig = (model.default_inputs()[1] - model.value("atmospheric_pressure")) / thesis.PSI
    assert abs(p.max() - supply_psig) < 0.1, "full apply must reach the supply pressure"


def test_semi_static_release_shows_travel_hysteresis_without_crossing(semi_static):
    """Fig. 4.3: the release curve lies at or above the apply curve (less travel for the same pressure)."""
    apply = semi_static.applying
    grid = np.linspace(0.12, 0.26, 15) * thesis.INCH
    p_apply = np.interp(grid, semi_static.travel[apply], semi_static.delivery_psig[apply])
    rel_travel = semi_static.travel[~apply][::-1]
    rel_p = semi_static.delivery_psig[~apply][::-1]
    p_release = np.interp(grid, rel_travel, rel_p)
    assert np.all(p_release >= p_apply - 0.05), "release curve crossed the apply curve"
    assert np.mean(p_release - p_apply) > 1.0, "no travel hysteresis"


def test_regularisations_do_not_move_the_published_numbers():
    """Laminar blend below 50 Pa and 1 um contact fade-in vs 10 Pa / 0.25 um: < 0.01 psi on the peaks."""
    default = create("brake_valve")
    sharper = create("brake_valve", overrides={"orifice_dp_transition": 10.0, "contact_width": 0.25e-6})
    for omega in (4.0, 20.0):
        a = thesis.sine_experiment(default, omega, duration=4.0, rtol=1e-5)
        b = thesis.sine_experiment(sharper, omega, duration=4.0, rtol=1e-5)
        assert abs(a.peak_psig - b.peak_psig) < 0.01, (omega, a.peak_psig, b.peak_psig)
        assert abs(a.lag_s - b.lag_s) <= 0.002


def test_the_text_friction_sharpness_also_reproduces_the_thesis():
    """Eq. 3.11 prints atan(100 f), the Appendix B listing atan(10 f); both stay inside the tolerances."""
    model = create("brake_valve", overrides={"friction_sharpness": 100.0})
    for omega, published in thesis.PUBLISHED_PEAK_PSIG.items():
        peak = thesis.sine_experiment(model, omega, duration=6.0).peak_psig
        assert abs(peak - published) <= 0.05 * published


def test_a_pedal_step_keeps_the_poppet_inside_its_stops_and_converges():
    """Not a thesis number: the listing's poppet has no travel limit and flew 177 mm open on
    an instant 0.3 in pedal step; with the stops it stays within ~0.7 mm of the 4 mm stop,
    and the settled pressure does not depend on the solver tolerance."""
    from valve_emulators.simulate import simulate

    model = create("brake_valve")
    supply = model.default_inputs()[1]
    t = np.array([0.0, 0.5, 2.0, 4.0])
    u = np.array([[0.0, supply], [0.3 * thesis.INCH, supply], [0.2 * thesis.INCH, supply], [0.2 * thesis.INCH, supply]])
    loose = simulate(model, t, u)
    tight = simulate(model, t, u, rtol=1e-6)
    for res in (loose, tight):
        poppet = res.column("poppet_position")
        assert poppet.max() < model.value("poppet_open_stop") + 0.7e-3
        assert poppet.min() > -model.value("inlet_rubber_height")
    settled = lambda r: (r.column("delivery_pressure")[-1] - model.value("atmospheric_pressure")) / thesis.PSI  # noqa: E731
    assert abs(settled(loose) - settled(tight)) < 0.1


def test_an_instant_pedal_release_vents_without_a_limit_cycle():
    """Not a thesis number (its releases are ramps): an instant release from 0.2 in, as the
    node's watchdog fail-safe commands it. The thesis' undamped rubber graduation block let
    the piston ring as a limit cycle (+-5.7 mm, delivery 36-42 psig for seconds, inlet
    re-opening each bounce); its rubber loss (graduation_spring_damping) settles it."""
    from valve_emulators.simulate import simulate

    for damping, vents in ((None, True), (0.0, False)):
        overrides = {} if damping is None else {"graduation_spring_damping": damping}
        model = create("brake_valve", overrides=overrides)
        supply = model.default_inputs()[1]
        t = np.array([0.0, 1.0, 3.0])
        u = np.array([[0.2 * thesis.INCH, supply], [0.0, supply], [0.0, supply]])
        res = simulate(model, t, u)
        gauge = (res.column("delivery_pressure") - model.value("atmospheric_pressure")) / thesis.PSI
        after = res.time >= 1.5
        assert (gauge[res.time < 1.0].min() > 10.0)
        assert (gauge[after].max() < 0.5) == vents, f"damping {damping}: max {gauge[after].max():.2f} psig"
