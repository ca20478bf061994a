"""The tick loop, compiled: what ``simulate`` runs (template, see ``trbdf2``)."""

from __future__ import annotations

from ..jit import FreeName, template
from .trbdf2 import CTL_H, FAILED, OK, keep_step_after_split

#: events closer than this fraction of a tick to a tick boundary are on it
EVENT_EPS = 1e-9

#: bound per model by ``kernels_for``: its ``integrate`` (``trbdf2``) and its ``output``
integrate = FreeName("integrate")
output = FreeName("output")


@template("integrate", "output")
def run_ticks(x, u0, p, t0, dt, n_ticks, ev_t, ev_u, x_rest, ws, ybuf, status):  # pragma: no cover
    """Loop ``n_ticks`` ticks of ``integrate`` (``ws``: the solver's :class:`~.trbdf2.Workspace`); outputs of
    tick k into ``ybuf[k]``.

    Template: ``integrate`` and ``output`` are bound per model. Events
    ``(ev_t[j], ev_u[j])`` replace the inputs at time ``ev_t[j]``; an event
    inside a tick splits it; one within ``EVENT_EPS`` ticks of a tick boundary
    counts as on it (sample times and ``k * dt`` differ in the last bit). A
    failed tick resets ``x`` to ``x_rest``.
    """
    # the workspace's arrays as locals: integrate takes them one by one (a tuple argument passed on in
    # every call costs the real-time loop ~0.1 us a tick, measured; docs/stepper.md)
    ctl, atol, xscale, jac, lu, piv, work, stats = ws
    u = u0.copy()
    j = 0
    n_ev = ev_t.shape[0]
    eps = EVENT_EPS * dt
    for k in range(n_ticks):
        ta = t0 + k * dt
        tb = t0 + (k + 1) * dt
        while j < n_ev and ev_t[j] <= ta + eps:
            u[:] = ev_u[j]
            j += 1
        t = ta
        worst = OK
        while j < n_ev and ev_t[j] < tb - eps:
            rc = integrate(x, u, p, t, ev_t[j], ctl, atol, xscale, jac, lu, piv, work, stats)
            worst = max(worst, rc)
            if rc == FAILED:
                x[:] = x_rest
            t = ev_t[j]
            u[:] = ev_u[j]
            j += 1
        h_keep = ctl[CTL_H]
        rc = integrate(x, u, p, t, tb, ctl, atol, xscale, jac, lu, piv, work, stats)
        if t > ta:
            keep_step_after_split(ctl, h_keep)
        worst = max(worst, rc)
        if rc == FAILED:
            x[:] = x_rest
        status[k] = worst
        output(tb, x, u, p, ybuf[k])
    u0[:] = u
    return j
