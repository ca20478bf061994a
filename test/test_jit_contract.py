"""The compile contract: kernel templates declare their free names, and ``specialise`` checks the bindings.

A template whose bindings are wrong is refused when it is specialised, with
the names at fault, not at the first call of the compiled copy.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from valve_emulators import jit
from valve_emulators.jit import FreeName, specialise, template
from valve_emulators.stepper import realtime, ticks, trbdf2

#: the template module's placeholder for the free name ``scale``
scale = FreeName("scale")


@jit.njit
def _double(v):  # pragma: no cover - compiled
    return 2.0 * v


@template("scale")
def _scaled_sum(a):  # pragma: no cover - compiled copies only
    total = 0.0
    for v in a:
        total += scale(v)
    return total


@template("scale")
def _reads_an_undeclared_name(a):  # pragma: no cover - never compiled
    return scale(a[0]) + offset(a[0])  # noqa: F821 - the mistake this test is about


@template("scale", "shift")
def _declares_an_unread_name(a):  # pragma: no cover - never compiled
    return scale(a[0])


def _not_a_template(a):  # pragma: no cover - never compiled
    return a[0]


def test_a_template_with_its_free_names_bound_compiles_and_calls_them():
    kernel = specialise(_scaled_sum, "double", scale=_double)
    assert kernel(np.array([1.0, 2.5])) == 7.0


def test_a_missing_binding_is_refused_at_specialise_time_naming_it():
    with pytest.raises(TypeError, match=r"_scaled_sum: no binding for scale"):
        specialise(_scaled_sum, "none")


def test_a_binding_the_template_does_not_declare_is_refused():
    with pytest.raises(TypeError, match=r"bindings for names it does not declare: rhs"):
        specialise(_scaled_sum, "extra", scale=_double, rhs=_double)


def test_a_template_reading_an_unbound_name_is_refused_at_specialise_time():
    with pytest.raises(TypeError, match=r"reads names neither declared free nor defined in .*: offset"):
        specialise(_reads_an_undeclared_name, "undeclared", scale=_double)


def test_a_declared_name_the_template_never_reads_is_refused():
    with pytest.raises(TypeError, match=r"declares free names it never reads: shift"):
        specialise(_declares_an_unread_name, "unread", scale=_double, shift=_double)


def test_only_templates_are_specialised():
    with pytest.raises(TypeError, match=r"_not_a_template is not a kernel template"):
        specialise(_not_a_template, "plain")


def test_a_free_name_called_from_python_says_what_it_is():
    with pytest.raises(TypeError, match=r"'scale' is a free name of a kernel template"):
        _scaled_sum(np.array([1.0]))


@pytest.mark.parametrize("kernel, names", [
    (trbdf2.jacobian, ("rhs",)),
    (trbdf2.newton_stage, ("rhs",)),
    (trbdf2.integrate, ("rhs", "jacobian", "newton_stage")),
    (ticks.run_ticks, ("integrate", "output")),
    (realtime.rt_chunk, ("integrate", "output", "monotonic_ns", "sleep_until_ns")),
])
def test_the_stepper_templates_declare_exactly_the_names_they_read_unbound(kernel, names):
    assert jit.free_names(kernel) == names
    jit.check_bindings(kernel, dict.fromkeys(names))  # (what the names are bound to is not checked)


def _module_level_rebindings(path: Path) -> list[str]:
    """``module.name = ...`` statements at the top level of ``path`` that assign to an imported module."""
    tree = ast.parse(path.read_text())
    imported = {alias.asname or alias.name.split(".")[0] for node in tree.body
                if isinstance(node, ast.Import | ast.ImportFrom) for alias in node.names}
    found = []
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
            node, ast.AnnAssign | ast.AugAssign) else []
        for target in targets:
            if isinstance(target, ast.Attribute) and isinstance(target.value, ast.Name) \
                    and target.value.id in imported:
                found.append(f"{path.name}:{node.lineno} {ast.unparse(target)}")
    return found


def test_no_module_rebinds_another_modules_functions_at_import():
    """The generic numerics (LU, error norm, step-size rule) are compiled where they are defined."""
    package = Path(jit.__file__).parent
    found = [hit for path in sorted(package.rglob("*.py")) for hit in _module_level_rebindings(path)]
    assert not found, "module-level assignments to another module's names:\n  " + "\n  ".join(found)
    assert all(hasattr(f, "py_func") for f in (trbdf2.lu_factor, trbdf2.lu_solve, trbdf2.error_norm,
                                               trbdf2.keep_step_after_split))
