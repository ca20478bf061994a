"""Sim-to-real gap diagnosis: where the model departs, which unmodelled effect, how far it shrinks.

One concern per module:

* :mod:`.data`: measured traces (CSV, rosbag2) on the model's tick grid, the train/held-out split;
* :mod:`.replay`: the inputs through a (possibly augmented) model, the node's own stepper;
* :mod:`.baseline`: gap metrics, noise floor, localisation (outputs, regimes, windows, bands);
* :mod:`.effects`: the catalogue of candidate effects (add one by subclassing :class:`Effect`;
  a valve's own are in its package, ``valves/<valve>/gap.py``);
* :mod:`.excitation`: how the benchmark drives a valve (each valve's ``gap.EXCITATION``);
* :mod:`.fitting`: bounded multi-start fits on training data, in parallel;
* :mod:`.verdict`: scores with an information-criterion penalty and the honest verdict;
* :mod:`.diagnosis`: :class:`Diagnosis`, the estimator that runs it all;
* :mod:`.report`: JSON, Markdown and PNG report;
* :mod:`.benchmark`: blind cases with withheld effects.
"""

from .data import GapInputError, Recording, load
from .diagnosis import SCHEMA, Diagnosis
from .effects import Effect, EffectParameter, ParameterEffect, catalogue

__all__ = ["Diagnosis", "Effect", "EffectParameter", "GapInputError", "ParameterEffect", "Recording",
           "SCHEMA", "catalogue", "load"]
