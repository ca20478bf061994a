"""Which state each right-hand side reads: the sparsity of a model's Jacobian, and its column groups.

:func:`column_groups` finds where ``f_i`` may depend on ``x_j`` by forward
differences at many probe points (each model's rest guesses, spread by 0, 1 %,
10 %, 30 %, 1x and 3x its state scales, with random inputs inside their
declared ranges: contacts, laps and flow reversals are reached), and colours the
columns greedily, largest first, so that no two columns of one colour share a
row (Curtis, Powell & Reid 1974). The compiled ``jacobian`` then takes one
right-hand side per colour instead of one per state. A dependence the probes
missed is caught where it first shows: ``jacobian`` checks every
``JAC_CHECK_EVERY``-th Jacobian column by column and falls back to columns one
by one for good (:data:`~.trbdf2.ST_PATTERN_MISSES`).

Along every valve's demo trajectory the probes' pattern holds every non-zero
(``test/test_stepper_sparsity.py``). The real-time runtime uses the groups
(:meth:`~valve_emulators.stepper.FixedRateStepper.use_column_groups`): the
EPVA's 17 x 17 Jacobian has 53-55 non-zeros in 7 groups, so a heavy tick's
Jacobians cost 7 right-hand sides instead of 17 each; offline paths keep the
columns one by one (the numbers are the same to the bit either way).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from . import trbdf2 as _t

if TYPE_CHECKING:
    from ..models.base import ValveModel

#: probe points per model (6 spreads x 2 rest guesses x random inputs)
PROBES = 300
_SPREADS = (0.0, 0.01, 0.1, 1.0, 3.0, 0.3)
_STEP = 1.5e-8  # ~sqrt(machine epsilon), as the compiled Jacobian


def pattern(model: ValveModel, rhs: Any, p: np.ndarray, probes: int = PROBES, seed: int = 0) -> np.ndarray:
    """``pattern[i, j]``: ``f_i`` changed when ``x_j`` did at some probe point (or was not finite there)."""
    n = len(model.states)
    scale = model.state_scales()
    rng = np.random.default_rng(seed)
    u_default = model.default_inputs()
    bases = [model.initial_guess(u_default), model.initial_guess(model.fail_safe_inputs(u_default))]
    seen = np.zeros((n, n), dtype=bool)
    seen[np.diag_indices(n)] = True
    f0, f1 = np.zeros(n), np.zeros(n)
    for q in range(probes):
        x = bases[q % 2] + _SPREADS[q % len(_SPREADS)] * scale * rng.standard_normal(n)
        u = u_default.copy()
        if q % 3:
            for k, sig in enumerate(model.inputs):
                if np.isfinite(sig.minimum) and np.isfinite(sig.maximum):
                    u[k] = rng.uniform(sig.minimum, sig.maximum)
        rhs(0.0, x, u, p, f0)
        bad0 = ~np.isfinite(f0)
        for j in range(n):
            xj = x.copy()
            xj[j] += _STEP * max(abs(x[j]), scale[j])
            rhs(0.0, xj, u, p, f1)
            seen[:, j] |= (f1 != f0) | bad0 | ~np.isfinite(f1)
    return seen


def colour(seen: np.ndarray) -> np.ndarray:
    """A colour per column, no two columns of a colour sharing a row (greedy, densest column first)."""
    n = seen.shape[1]
    colours = -np.ones(n, dtype=np.int64)
    for j in sorted(range(n), key=lambda c: (-int(seen[:, c].sum()), c)):
        taken = {int(colours[c]) for c in range(n) if colours[c] >= 0 and bool((seen[:, c] & seen[:, j]).any())}
        k = 0
        while k in taken:
            k += 1
        colours[j] = k
    return colours


_CACHE: dict[tuple[type, bytes], tuple[int, np.ndarray]] = {}
_CACHE_SIZE = 32


def column_groups(model: ValveModel, rhs: Any, p: np.ndarray) -> tuple[int, np.ndarray]:
    """``(groups, rows)``: the rows the compiled ``jacobian`` reads after the solver's in ``work``
    (``trbdf2.GROUP_ROW`` on), or ``(0, ...)`` where grouping saves nothing (as many groups as states).

    Kept per model class and parameter vector (a parameter switched on can add a dependence).
    """
    key = (type(model), np.asarray(p, dtype=np.float64).tobytes())
    hit = _CACHE.get(key)
    if hit is None:
        hit = _CACHE[key] = _column_groups(model, rhs, p)
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
    return hit[0], hit[1].copy()


def _column_groups(model: ValveModel, rhs: Any, p: np.ndarray) -> tuple[int, np.ndarray]:
    groups, rows = pack(pattern(model, rhs, p))
    return (groups if groups < rows.shape[1] else 0), rows


def pack(seen: np.ndarray) -> tuple[int, np.ndarray]:
    """``(groups, rows)`` of a pattern: its colouring laid out as the ``work`` rows from
    ``trbdf2.GROUP_ROW`` on (the group of each column, the owner of each row per group, the pattern)."""
    n = seen.shape[0]
    colours = colour(seen)
    rows = np.zeros((_t.workspace_rows(n) - _t.GROUP_ROW, n))
    rows[0] = colours
    owner0, pattern0 = _t.OWNER_ROW - _t.GROUP_ROW, _t.OWNER_ROW - _t.GROUP_ROW + n
    rows[owner0:owner0 + n] = -1.0
    for i, j in zip(*np.nonzero(seen)):
        rows[owner0 + colours[j], i] = j
    rows[pattern0:pattern0 + n] = seen
    return int(colours.max()) + 1, rows
