"""The fixed-rate stiff stepper shared by every valve, one concern per module.

* :mod:`.fixed_rate`: :class:`FixedRateStepper` (one bounded tick at a time, ``run`` in compiled
  code, the real-time chunk) and :func:`settle` (a model at rest);
* :mod:`.kernels`: :func:`kernels_for`, the templates below compiled for one model class;
* :mod:`.trbdf2`: the integrator (TR-BDF2, simplified Newton), the templates ``jacobian``,
  ``newton_stage``, ``integrate``;
* :mod:`.ticks`: the compiled tick loop (``run_ticks``); :mod:`.realtime`: the real-time loop
  (``rt_chunk``) and its rings; :mod:`.transmit`: frames sent from the loop; :mod:`.clock`:
  CLOCK_MONOTONIC from compiled code; :mod:`.floor`: the machine's floor; :mod:`.reference`:
  the ``solve_ivp`` stepper.
"""

from __future__ import annotations

from .fixed_rate import FixedRateStepper, TickStats, settle
from .kernels import Kernels, kernels_for
from .trbdf2 import CAPPED, FAILED, OK

__all__ = ["FixedRateStepper", "TickStats", "OK", "CAPPED", "FAILED", "Kernels", "kernels_for", "settle"]
