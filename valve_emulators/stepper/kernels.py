"""The compiled kernels of one model class: the stepper's templates specialised for it.

:func:`kernels_for` binds the free names of the templates (:func:`valve_emulators.jit.template`) to
one model's compiled ``rhs`` and ``output``: ``trbdf2``'s ``jacobian``, ``newton_stage`` and
``integrate``, then the loops built on ``integrate`` (``ticks.run_ticks``, what ``simulate`` runs;
``realtime.rt_chunk``, the real-time loop), which take the solver's arrays as one
:class:`~.trbdf2.Workspace`. Each copy is compiled once per class and cached on disk.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .. import jit
from . import clock as _clock
from . import realtime as _rt
from . import trbdf2 as _t
from .ticks import run_ticks as _run_ticks


@dataclass
class Kernels:
    """The compiled functions of one model class."""

    integrate: Any
    run_ticks: Any
    rt_chunk: Any
    output: Any
    rhs: Any
    tag: str = ""
    _virtual: Any = None

    def virtual_clock_chunk(self) -> Any:
        """``rt_chunk`` on the virtual clock of :mod:`.clock` (compiled on first use; for tests).

        Its ``timespec`` argument is the clock: ``[now_ns, ns each reading costs]``.
        """
        if self._virtual is None:
            self._virtual = jit.specialise(_rt.rt_chunk, f"{self.tag}_virtual_clock", integrate=self.integrate,
                                           output=self.output, monotonic_ns=_clock.virtual_now_ns,
                                           sleep_until_ns=_clock.virtual_sleep_until_ns)
        return self._virtual


_KERNELS: dict[type, Kernels] = {}


def kernels_for(model_cls: type) -> Kernels:
    """Compile (or fetch from the on-disk cache) the stepper for a model class."""
    ker = _KERNELS.get(model_cls)
    if ker is None:
        tag = f"{model_cls.__module__.rsplit('.', 1)[-1]}_{model_cls.__name__}"
        rhs = model_cls.rhs
        jac = jit.specialise(_t.jacobian, tag, rhs=rhs)
        newton = jit.specialise(_t.newton_stage, tag, rhs=rhs)
        integ = jit.specialise(_t.integrate, tag, rhs=rhs, jacobian=jac, newton_stage=newton)
        run = jit.specialise(_run_ticks, tag, integrate=integ, output=model_cls.output)
        chunk = jit.specialise(_rt.rt_chunk, tag, integrate=integ, output=model_cls.output,
                               monotonic_ns=_clock.monotonic_ns, sleep_until_ns=_clock.sleep_until_ns)
        ker = Kernels(integ, run, chunk, model_cls.output, rhs, tag)
        _KERNELS[model_cls] = ker
    return ker
