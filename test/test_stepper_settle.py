"""The stepper layer settles a model to rest; the model keeps the result (no model <-> stepper knot).

``ValveModel.rest_state`` used to build and run a ``FixedRateStepper`` itself
(whose constructor calls ``rest_state``); it now asks
:func:`valve_emulators.stepper.settle`, and the rest states are the same to
the bit for every valve and variant.
"""

from __future__ import annotations

import numpy as np
import pytest

from valve_emulators import stepper
from valve_emulators.models import VALVES, load_class
from valve_emulators.stepper import fixed_rate
from valve_emulators.stepper.fixed_rate import FixedRateStepper, settle


def _model_classes():
    for name, target in VALVES.items():
        cls = load_class(target)
        yield pytest.param(cls, id=name)
        for variant, path in cls.variants.items():
            other = load_class(path)
            if other is not cls:
                yield pytest.param(other, id=f"{name}-{variant}")


def _settled_as_before(model, u):
    """What ``rest_state`` computed before ``settle`` existed: its own stepper from the guess."""
    guess = model.initial_guess(u)
    st = FixedRateStepper(model, model.default_rate_hz, state=guess, inputs=u, rest_state=guess)
    st.run(int(round(model.settle_time * model.default_rate_hz)))
    return st.state.copy()


def test_the_stepper_lives_in_its_own_module_and_the_old_import_path_still_works():
    assert stepper.FixedRateStepper is fixed_rate.FixedRateStepper
    assert stepper.settle is fixed_rate.settle
    assert FixedRateStepper.__module__ == "valve_emulators.stepper.fixed_rate"


@pytest.mark.parametrize("cls", list(_model_classes()))
def test_rest_state_is_the_stepper_layers_settle_to_the_bit(cls):
    model = cls()
    for u in (model.default_inputs(), model.fail_safe_inputs(model.default_inputs())):
        before = _settled_as_before(model, u)
        assert model.rest_state(u).tobytes() == before.tobytes()
        assert settle(model, u).tobytes() == before.tobytes()


def test_settle_never_asks_the_model_for_its_rest_state(monkeypatch):
    cls = load_class(VALVES["servo_valve"])
    model = cls()
    u = model.default_inputs()

    def refused(*_args, **_kwargs):
        raise AssertionError("settle called rest_state")

    monkeypatch.setattr(model, "rest_state", refused)
    x = settle(model, u)
    assert x.shape == (len(model.states),) and np.all(np.isfinite(x))


def test_settle_from_the_rest_state_stays_at_rest():
    model = load_class(VALVES["servo_valve"])()
    u = model.default_inputs()
    rest = model.rest_state(u)
    again = settle(model, u, state=rest)
    assert np.all(np.abs(again - rest) <= 1e-9 * model.state_scales() + 1e-9 * np.abs(rest))
