"""TR-BDF2 with simplified Newton: the numerical core of every valve.

One step of TR-BDF2 (Bank et al. 1985; Hosea & Shampine, Appl. Numer. Math.
20 (1996) 21-37) advances ``y_n`` by ``h`` in two implicit stages that share
one iteration matrix ``M = I - d h J``:

* trapezoidal rule to ``t_n + gamma h``:
  ``z - d h f(z) = y_n + d h f(y_n)``
* BDF2 through ``y_n, z`` to ``t_n + h``:
  ``y - d h f(y) = w_z z - w_y y_n``

with ``gamma = 2 - sqrt(2)`` and ``d = gamma / 2``. The method is L-stable and
second order, so the 1e5 1/s poles of a stiff valve are damped in one step
instead of ringing. The local error estimate is Hosea & Shampine's
``k h^3 y'''`` from the second divided difference of ``f`` over the three
stage points, filtered through ``M^-1`` so that it stays meaningful on the
stiff components.

The Jacobian is a forward-difference one, evaluated only when needed (first
call, a Newton iteration that converges slowly or not at all, a rejected step,
or after ``JAC_MAX_AGE`` accepted steps) and otherwise re-used across
sub-steps and ticks; ``M`` is refactored when ``h`` changes.

The kernels in this file are *templates* (:func:`valve_emulators.jit.template`):
``rhs`` is a free name that :func:`valve_emulators.jit.specialise` binds to one
model's right-hand side (and ``integrate``'s ``jacobian`` and ``newton_stage``
to their copies for that model), so the call is direct (numba inlines it) and
the compiled code is cached.
Nothing here knows which valve it is integrating.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..jit import FreeName, njit, template

GAMMA = 2.0 - math.sqrt(2.0)
D = GAMMA / 2.0
W_Z = 1.0 / (GAMMA * (2.0 - GAMMA))
W_Y = (1.0 - GAMMA) ** 2 / (GAMMA * (2.0 - GAMMA))
ERR_K = (-3.0 * GAMMA**2 + 4.0 * GAMMA - 2.0) / (12.0 * (2.0 - GAMMA))
ERR_C0 = 2.0 * ERR_K / GAMMA
ERR_C1 = -2.0 * ERR_K / (GAMMA * (1.0 - GAMMA))
ERR_C2 = 2.0 * ERR_K / (1.0 - GAMMA)

# Layout of the persistent float64 ``ctl`` vector shared with Python.
CTL_H = 0  # step size proposed for the next sub-step (carried over ticks)
CTL_RTOL = 1
CTL_H_MIN = 2  # smallest sub-step before a step counts as failed
CTL_MAX_ATTEMPTS = 3  # hard cap on sub-step attempts per call
CTL_NEWTON_MAXIT = 4
CTL_JAC_OK = 5  # 1.0 while the stored Jacobian may be re-used
CTL_H_LU = 6  # the h that the stored LU factors belong to (0 = none)
CTL_JAC_AGE = 7  # accepted steps since the Jacobian was evaluated
CTL_H_MAX = 8  # largest sub-step (0 = the whole interval)
CTL_NGROUPS = 9  # column groups of a sparse Jacobian (work rows below); 0: every column on its own
CTL_JAC_COUNT = 10  # Jacobians since the last one checked against the sparsity pattern
CTL_SIZE = 11

# Layout of the int64 ``stats`` counters (cumulative; Python resets them).
ST_ACCEPTED = 0
ST_REJECTED = 1  # error test failed
ST_NEWTON_FAIL = 2  # Newton did not converge or produced non-finite values
ST_JAC_EVALS = 3
ST_RHS_EVALS = 4
ST_FORCED = 5  # sub-steps accepted without error test because of the cap
ST_FAILED = 6  # calls that failed and restored the starting state
ST_PATTERN_MISSES = 7  # a checked Jacobian had a non-zero outside the pattern: columns one by one since
ST_SIZE = 8

# Return codes of :func:`integrate`.
OK = 0
CAPPED = 1  # reached t1, but the attempt cap forced some sub-steps through
FAILED = 2  # could not reach t1; ``x`` holds its value from t0

JAC_MAX_AGE = 50
NEWTON_KAPPA = 0.05  # Newton stops when the estimated error < KAPPA * tol
FORCED_STEPS = 4  # after the cap, at most this many equal forced sub-steps

# Work-array rows: the solver's (kept in a replay's snapshot), then the sparse Jacobian's (see ``jacobian``)
_F0, _Z, _FZ, _Y, _FY, _C, _DX, _TMP, _ERR, _X0, _XP = range(11)
WORK_ROWS = 11
_JX = WORK_ROWS  # the state a Jacobian is taken at
_JD = WORK_ROWS + 1  # each column's difference step
GROUP_ROW = WORK_ROWS + 2  # the group of each column
OWNER_ROW = WORK_ROWS + 3  # n rows: row g, entry i = the column of group g that row i depends on, or -1
# then n rows: the pattern (row i, entry j = 1 where f_i may depend on x_j)
#: every this many Jacobians of a sparse one is taken column by column and checked against the pattern
JAC_CHECK_EVERY = 16


def workspace_rows(n: int) -> int:
    """Rows of the ``work`` array of an ``n``-state model."""
    return WORK_ROWS + 3 + 2 * n


@njit
def lu_factor(a, piv):  # pragma: no cover - compiled
    """In-place LU with partial pivoting; returns False for a singular matrix."""
    n = a.shape[0]
    for k in range(n):
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, n):
            v = abs(a[i, k])
            if v > big:
                big = v
                p = i
        piv[k] = p
        if big == 0.0 or not math.isfinite(big):
            return False
        if p != k:
            for j in range(n):
                tmp = a[k, j]
                a[k, j] = a[p, j]
                a[p, j] = tmp
        inv = 1.0 / a[k, k]
        for i in range(k + 1, n):
            a[i, k] *= inv
            lik = a[i, k]
            if lik != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= lik * a[k, j]
    return True


@njit
def lu_solve(lu, piv, b):  # pragma: no cover - compiled
    """Solve ``LU x = P b`` in place in ``b``."""
    n = lu.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= lu[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= lu[i, j] * b[j]
        b[i] = s / lu[i, i]


@njit
def error_norm(e, xa, xb, atol, rtol):  # pragma: no cover - compiled
    """RMS norm of ``e`` weighted by ``atol + rtol * max(|xa|, |xb|)``."""
    n = e.shape[0]
    acc = 0.0
    for i in range(n):
        w = atol[i] + rtol * max(abs(xa[i]), abs(xb[i]))
        r = e[i] / w
        acc += r * r
    return math.sqrt(acc / n)


# ---------------------------------------------------------------------------
# Templates (``rhs`` is bound per model by ``valve_emulators.jit.specialise``)
# ---------------------------------------------------------------------------

#: the model's right-hand side ``rhs(t, x, u, p, dxdt)``
rhs = FreeName("rhs")


@template("rhs")
def jacobian(t, x, u, p, f0, jac, xscale, tmp, work, ctl, stats):  # pragma: no cover
    """Forward-difference Jacobian ``jac[i, j] = d f_i / d x_j`` at ``(t, x)``.

    With ``ctl[CTL_NGROUPS]`` = G > 0 the columns are perturbed G groups at
    a time (Curtis, Powell & Reid, J. Inst. Maths Applics 13 (1974) 117-119):
    no two columns of a group share a row of the sparsity pattern in
    ``work``, so each entry comes out of one right-hand side per group, the
    same number to the bit as column by column (each column keeps its own
    step; a row reads only its one column of the group). Every
    :data:`JAC_CHECK_EVERY`-th Jacobian is taken column by column and
    checked against the pattern: a non-zero outside it switches the
    grouping off for good (``stats[ST_PATTERN_MISSES]``), so a pattern that
    missed a dependence costs at most that many approximate Jacobians.
    """
    n = x.shape[0]
    sq = math.sqrt(2.220446049250313e-16)
    groups = int(ctl[CTL_NGROUPS])
    if groups > 0:
        count = ctl[CTL_JAC_COUNT] + 1.0
        ctl[CTL_JAC_COUNT] = 0.0 if count >= JAC_CHECK_EVERY else count
        if count < JAC_CHECK_EVERY:
            for j in range(n):
                xj = x[j]
                work[_JX, j] = xj
                x[j] = xj + sq * max(abs(xj), xscale[j])
                work[_JD, j] = x[j] - xj  # exactly representable increment, as below
                x[j] = xj
            for i in range(n):
                for j in range(n):
                    jac[i, j] = 0.0
            for g in range(groups):
                for j in range(n):
                    if work[GROUP_ROW, j] == g:
                        x[j] = work[_JX, j] + work[_JD, j]
                rhs(t, x, u, p, tmp)
                for j in range(n):
                    if work[GROUP_ROW, j] == g:
                        x[j] = work[_JX, j]
                for i in range(n):
                    c = int(work[OWNER_ROW + g, i])
                    if c >= 0:
                        jac[i, c] = (tmp[i] - f0[i]) / work[_JD, c]
            stats[ST_JAC_EVALS] += 1
            stats[ST_RHS_EVALS] += groups
            return
    for j in range(n):
        xj = x[j]
        delta = sq * max(abs(xj), xscale[j])
        x[j] = xj + delta
        delta = x[j] - xj  # exactly representable increment
        rhs(t, x, u, p, tmp)
        x[j] = xj
        for i in range(n):
            jac[i, j] = (tmp[i] - f0[i]) / delta
    stats[ST_JAC_EVALS] += 1
    stats[ST_RHS_EVALS] += n
    if groups > 0:
        pattern = OWNER_ROW + n
        for i in range(n):
            for j in range(n):
                if jac[i, j] != 0.0 and work[pattern + i, j] == 0.0:
                    ctl[CTL_NGROUPS] = 0.0
                    stats[ST_PATTERN_MISSES] += 1
                    return


@template("rhs")
def newton_stage(t, c, z, fz, u, p, dh, lu, piv, atol, rtol, maxit, dx, stats):  # pragma: no cover
    """Solve ``z - dh f(t, z) = c`` by simplified Newton from the guess in ``z``.

    On success ``fz`` holds ``f(t, z)`` consistent with the converged ``z``
    (taken from the stage equation, no extra evaluation). Returns
    ``(converged, contraction_rate)``.
    """
    n = z.shape[0]
    theta = 0.0
    prev = 0.0
    for it in range(maxit):
        rhs(t, z, u, p, fz)
        stats[ST_RHS_EVALS] += 1
        for i in range(n):
            dx[i] = c[i] - z[i] + dh * fz[i]
        lu_solve(lu, piv, dx)
        for i in range(n):
            z[i] += dx[i]
        nrm = error_norm(dx, z, z, atol, rtol)
        if not (nrm < 1e300):  # NaN or inf
            return False, 10.0
        if it == 0:
            if nrm < 1e-3 * NEWTON_KAPPA:
                break
        else:
            theta = nrm / prev if prev > 0.0 else 0.0
            if theta >= 0.99:
                return False, theta
            if theta / (1.0 - theta) * nrm < NEWTON_KAPPA:
                break
        prev = nrm
        if it == maxit - 1:
            return False, theta
    for i in range(n):
        fz[i] = (z[i] - c[i]) / dh
        if not math.isfinite(z[i]):
            return False, 10.0
    return True, theta


@template("rhs", "jacobian", "newton_stage")
def integrate(x, u, p, t0, t1, ctl, atol, xscale, jac, lu, piv, work, stats):  # pragma: no cover
    """Advance ``x`` from ``t0`` to exactly ``t1`` with inputs ``u`` held.

    Adaptive sub-steps with a hard cap of ``ctl[CTL_MAX_ATTEMPTS]`` attempts;
    past it, the rest of the interval is covered by at most ``FORCED_STEPS``
    equal steps without error test (counted in ``stats[ST_FORCED]``). If even
    those fail, ``x`` is restored to its value at ``t0`` and ``FAILED`` is
    returned: no NaN ever leaves this function.
    """
    n = x.shape[0]
    rtol = ctl[CTL_RTOL]
    h_min = ctl[CTL_H_MIN]
    max_attempts = int(ctl[CTL_MAX_ATTEMPTS])
    maxit = int(ctl[CTL_NEWTON_MAXIT])
    h_max = ctl[CTL_H_MAX]
    span = t1 - t0
    if span <= 0.0:
        return OK
    if h_max <= 0.0 or h_max > span:
        h_max = span
    f0 = work[_F0]
    z = work[_Z]
    fz = work[_FZ]
    y = work[_Y]
    fy = work[_FY]
    c = work[_C]
    dx = work[_DX]
    tmp = work[_TMP]
    err = work[_ERR]
    x_start = work[_X0]
    for i in range(n):
        x_start[i] = x[i]

    t = t0
    h = ctl[CTL_H]
    if not (h > 0.0) or h > h_max:
        h = h_max
    attempts = 0
    forced = False
    forced_left = 0
    status = OK
    rejected_before = False
    while t < t1:
        remaining = t1 - t
        if forced:
            h = remaining / forced_left
        else:
            if attempts >= max_attempts:
                forced = True
                forced_left = FORCED_STEPS
                status = CAPPED
                continue
            if h > h_max:
                h = h_max
        h_step = h
        last = False
        if h_step >= remaining * (1.0 - 1e-9) or (not forced and h_step * 1.05 >= remaining):
            h_step = remaining
            last = True
        attempts += 1

        # f at the step start is always evaluated afresh: the forward
        # differences of the Jacobian need it exact.
        rhs(t, x, u, p, f0)
        stats[ST_RHS_EVALS] += 1
        if ctl[CTL_JAC_OK] == 0.0:
            jacobian(t, x, u, p, f0, jac, xscale, tmp, work, ctl, stats)
            ctl[CTL_JAC_OK] = 1.0
            ctl[CTL_JAC_AGE] = 0.0
            ctl[CTL_H_LU] = 0.0
        fresh_jac = ctl[CTL_JAC_AGE] == 0.0
        dh = D * h_step
        lu_ok = True
        if ctl[CTL_H_LU] != h_step:
            for i in range(n):
                for j in range(n):
                    lu[i, j] = -dh * jac[i, j]
                lu[i, i] += 1.0
            lu_ok = lu_factor(lu, piv)
            ctl[CTL_H_LU] = h_step if lu_ok else 0.0

        converged = False
        theta1 = 0.0
        theta2 = 0.0
        if lu_ok:
            # Stage 1: trapezoidal rule to t + gamma h.
            for i in range(n):
                c[i] = x[i] + dh * f0[i]
                z[i] = x[i] + GAMMA * h_step * f0[i]
            converged, theta1 = newton_stage(
                t + GAMMA * h_step, c, z, fz, u, p, dh, lu, piv, atol, rtol, maxit, dx, stats
            )
            if converged:
                # Stage 2: BDF2 to t + h; extrapolated guess through y_n, z.
                for i in range(n):
                    c[i] = W_Z * z[i] - W_Y * x[i]
                    y[i] = x[i] + (z[i] - x[i]) / GAMMA
                converged, theta2 = newton_stage(
                    t + h_step, c, y, fy, u, p, dh, lu, piv, atol, rtol, maxit, dx, stats
                )
        if not converged:
            stats[ST_NEWTON_FAIL] += 1
            if not fresh_jac:
                ctl[CTL_JAC_OK] = 0.0  # retry with a fresh Jacobian, same h
                continue
            if forced:
                break
            h = 0.25 * h_step
            if h < h_min:
                break
            continue

        # Local error estimate, filtered through M^-1.
        for i in range(n):
            err[i] = h_step * (ERR_C0 * f0[i] + ERR_C1 * fz[i] + ERR_C2 * fy[i])
        lu_solve(lu, piv, err)
        enorm = error_norm(err, x, y, atol, rtol)
        if not (enorm < 1e300):
            enorm = 1e300

        if forced or enorm <= 1.0:
            for i in range(n):
                x[i] = y[i]
            t = t1 if last else t + h_step
            stats[ST_ACCEPTED] += 1
            if forced:
                stats[ST_FORCED] += 1
                forced_left -= 1
                if forced_left <= 0 and t < t1:
                    forced_left = 1
            ctl[CTL_JAC_AGE] += 1.0
            if max(theta1, theta2) > 0.3 or ctl[CTL_JAC_AGE] >= JAC_MAX_AGE:
                ctl[CTL_JAC_OK] = 0.0
            if not forced:
                fac = 5.0 if enorm < 1e-10 else min(5.0, max(0.2, 0.9 * enorm ** (-1.0 / 3.0)))
                if rejected_before:
                    fac = min(fac, 1.0)  # no growth right after a rejection
                if 1.0 <= fac <= 1.25:
                    fac = 1.0  # keep h (and the LU factors) when the gain is small
                if not last or h_step * fac < h:
                    h = h_step * fac
                elif fac > 1.0:
                    h = max(h, h_step * fac)
            rejected_before = False
        else:
            stats[ST_REJECTED] += 1
            rejected_before = True
            h = h_step * max(0.1, 0.9 * enorm ** (-1.0 / 3.0))
            if not fresh_jac:
                ctl[CTL_JAC_OK] = 0.0
            if h < h_min:
                break

    if t < t1:
        for i in range(n):
            x[i] = x_start[i]
        ctl[CTL_JAC_OK] = 0.0
        ctl[CTL_H] = h_max
        stats[ST_FAILED] += 1
        return FAILED
    ctl[CTL_H] = min(h, h_max)
    return status


@njit
def keep_step_after_split(ctl, h_keep):  # pragma: no cover - compiled
    """After a tick's last piece, cut short by the tick end after a split (an input edge inside the tick),
    the next tick starts from the step size the error control had before that piece (``h_keep``), not
    from the piece: a 1e-9 s piece before a tick end cost the next tick 17 sub-steps instead of 9."""
    if ctl[CTL_H] < h_keep:
        ctl[CTL_H] = h_keep


class Workspace(NamedTuple):
    """The arrays the solver works in, one per stepper: :func:`integrate`'s arguments after the times.

    The compiled loops (``ticks.run_ticks``, ``realtime.rt_chunk``) take it as one argument (and its
    arrays apart, once a call); plain Python calls ``integrate(x, u, p, t0, t1, *ws)``.
    """

    ctl: np.ndarray  # float64 [CTL_SIZE]: tolerances, limits, the step size carried between calls
    atol: np.ndarray  # float64 [n]: absolute tolerance per state
    xscale: np.ndarray  # float64 [n]: typical magnitude per state (Newton's scaling)
    jac: np.ndarray  # float64 [n, n]: the Jacobian it re-uses
    lu: np.ndarray  # float64 [n, n]: its LU factors
    piv: np.ndarray  # int64 [n]: their pivots
    work: np.ndarray  # float64 [workspace_rows(n), n]: stage vectors, the sparse Jacobian's groups
    stats: np.ndarray  # int64 [ST_SIZE]: counters


def new_workspace(ctl: np.ndarray, atol: np.ndarray, xscale: np.ndarray, stats: np.ndarray) -> Workspace:
    """A :class:`Workspace` around these settings and counters (the matrices allocated here, once per stepper)."""
    n = atol.shape[0]
    return Workspace(ctl, atol, xscale, np.zeros((n, n)), np.zeros((n, n)), np.zeros(n, dtype=np.int64),
                     np.zeros((workspace_rows(n), n)), stats)
