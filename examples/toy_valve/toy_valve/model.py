"""Direct-acting proportional pressure-reducing valve (a textbook model).

States: spool position ``x`` (m, 0 = closed), spool velocity ``v`` (m/s),
outlet chamber pressure ``P`` (Pa, absolute). Inputs: solenoid current ``i``
(A), supply pressure ``P_s`` (Pa, absolute); the tank is at atmosphere.

Spool (Newton)::

    m dv/dt = k_i i - F_0 - k_s x - A_fb (P - P_atm) - c v + F_stop

with the end stops at 0 and ``x_max`` as one-sided spring-dampers
(:func:`valve_emulators.physics.contact.one_sided_spring_damper`). Outlet
chamber (continuity, constant bulk modulus)::

    dP/dt = beta / V (Q_in - Q_load),  Q_in = C_d w x sqrt(2 / rho (P_s - P)),
    Q_load = K_load (P - P_atm)

``Q_in`` through :func:`valve_emulators.physics.orifice.turbulent_orifice`
(laminar blend below ``orifice_dp_transition``). At steady state the outlet
pressure above atmosphere is ``(k_i i - F_0 - k_s x) / A_fb``: about 20 bar
at 1 A with the shipped values.
"""

from __future__ import annotations

import numpy as np

from valve_emulators.jit import njit
from valve_emulators.models.base import ParameterError, Signal, StateVar, ValveModel
from valve_emulators.physics.contact import one_sided_spring_damper
from valve_emulators.physics.orifice import turbulent_orifice

PARAMETERS = (
    "force_gain", "spring_preload", "spring_rate", "feedback_area", "spool_mass", "spool_damping", "stroke",
    "port_width", "discharge_coefficient", "oil_density", "bulk_modulus", "outlet_volume", "load_conductance",
    "stop_stiffness", "stop_damping", "contact_width", "orifice_dp_transition", "atmospheric_pressure",
)
(P_KI, P_F0, P_KS, P_AFB, P_M, P_C, P_XMAX, P_W, P_CD, P_RHO, P_BETA, P_V, P_KL, P_KSTOP, P_CSTOP, P_WIDTH,
 P_DPT, P_ATM) = range(len(PARAMETERS))
X_X, X_V, X_P = range(3)
U_I, U_PS = range(2)
Y_P, Y_Q, Y_X, Y_QL = range(4)


@njit
def inlet_flow(x, u, p):
    """Q_in (m^3/s): the metering edge, area C_d w x while open."""
    area = p[P_CD] * p[P_W] * max(x[X_X], 0.0)
    return turbulent_orifice(area, u[U_PS] - x[X_P], p[P_RHO], p[P_DPT])


@njit
def toy_valve_rhs(t, x, u, p, dxdt) -> None:
    """Spool and outlet chamber (module docstring)."""
    stops = (one_sided_spring_damper(-x[X_X], -x[X_V], p[P_KSTOP], p[P_CSTOP], p[P_WIDTH])
             - one_sided_spring_damper(x[X_X] - p[P_XMAX], x[X_V], p[P_KSTOP], p[P_CSTOP], p[P_WIDTH]))
    force = (p[P_KI] * u[U_I] - p[P_F0] - p[P_KS] * x[X_X] - p[P_AFB] * (x[X_P] - p[P_ATM])
             - p[P_C] * x[X_V] + stops)
    dxdt[X_X] = x[X_V]
    dxdt[X_V] = force / p[P_M]
    q_load = p[P_KL] * (x[X_P] - p[P_ATM])
    dxdt[X_P] = p[P_BETA] / p[P_V] * (inlet_flow(x, u, p) - q_load)


@njit
def toy_valve_output(t, x, u, p, y) -> None:
    """Outlet pressure (absolute), load flow, spool position, inlet flow."""
    y[Y_P] = x[X_P]
    y[Y_Q] = p[P_KL] * (x[X_P] - p[P_ATM])
    y[Y_X] = x[X_X]
    y[Y_QL] = inlet_flow(x, u, p)


class ToyValve(ValveModel):
    """Proportional pressure-reducing valve: solenoid current in, outlet pressure out."""

    name = "toy_valve"
    title = "Direct-acting proportional pressure-reducing valve (example valve package)"
    source = "textbook model (examples/toy_valve); not from a seed paper"
    inputs = (
        Signal("solenoid_current", "A", "solenoid coil current", 0.0, 0.0, 2.0),
        Signal("supply_pressure", "Pa", "supply pressure, absolute (default 50 bar gauge)",
               5.0e6 + 101325.0, 101325.0, 3.5e7),
    )
    primary_outputs = 2
    outputs = (
        Signal("outlet_pressure", "Pa", "outlet chamber pressure, absolute"),
        Signal("load_flow", "m^3/s", "flow into the load"),
        Signal("spool_position", "m", "spool travel, 0 = closed"),
        Signal("inlet_flow", "m^3/s", "flow through the metering edge"),
    )
    states = (
        StateVar("x", "m", "spool position", 1.0e-4),
        StateVar("v", "m/s", "spool velocity", 1.0e-2),
        StateVar("P", "Pa", "outlet chamber pressure", 1.0e6),
    )
    parameter_names = PARAMETERS
    rhs = toy_valve_rhs
    output = toy_valve_output
    fail_safe = {"solenoid_current": 0.0}
    rtol = 1e-4
    default_rate_hz = 1000.0
    settle_time = 1.0

    def validate(self, values) -> None:
        for name in PARAMETERS:
            if name not in ("spring_preload", "spool_damping", "stop_damping", "contact_width",
                            "orifice_dp_transition") and values[name] <= 0.0:
                raise ParameterError(f"toy_valve parameter {name} must be > 0, got {values[name]}")

    def initial_guess(self, u: np.ndarray) -> np.ndarray:
        """Closed spool at rest, outlet at atmosphere."""
        return np.array([0.0, 0.0, self.value("atmospheric_pressure")])
