"""Numba compilation with an on-disk cache that can never be stale.

Numba's own ``cache=True`` keys a cached function on its *own* source file
only: when a helper in another file changes (an orifice law, the stepper), a
model that inlined it would silently keep running the old machine code. We
therefore point numba's cache at a directory named after a hash of every
source file that compiled code is built from (``COMPILED_SOURCES``: models, valves,
physics, stepper) and the Python/numba/numpy versions. Any edit gives a
fresh cache directory, an unchanged install re-uses its compiled kernels, so a
node does not re-compile at every start.

Import this module before anything that is decorated with :func:`njit`.
"""

from __future__ import annotations

import builtins
import dis
import hashlib
import os
import sys
import types as _pytypes
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

_PACKAGE_DIR = Path(__file__).resolve().parent


#: the parts of the package that compiled code is made of (the valves' models among them; the CLI, nodes and
#: the like are plain Python: editing them must not force a recompile)
COMPILED_SOURCES = ("jit.py", "models", "physics", "stepper", "valves")


def _source_digest() -> str:
    digest = hashlib.sha256()
    paths = []
    for entry in COMPILED_SOURCES:
        target = _PACKAGE_DIR / entry
        paths += [target] if target.is_file() else sorted(target.rglob("*.py"))
    for path in paths:
        digest.update(str(path.relative_to(_PACKAGE_DIR)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _default_cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "valve_emulators" / "numba"


def _configure_cache() -> Path | None:
    """Select the cache directory; returns it (None when caching is off)."""
    if os.environ.get("VALVE_EMULATORS_NO_JIT_CACHE"):
        return None
    import numpy

    root = Path(os.environ.get("VALVE_EMULATORS_CACHE_DIR", _default_cache_root()))
    tag = f"py{sys.version_info.major}{sys.version_info.minor}-np{numpy.__version__}"
    try:
        import importlib.metadata as md

        tag += f"-nb{md.version('numba')}"
    except Exception:  # pragma: no cover - numba without metadata
        pass
    cache_dir = root / f"{tag}-{_source_digest()}"
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(cache_dir)
    return cache_dir


CACHE_DIR = _configure_cache()

import numba  # noqa: E402  (must follow the cache configuration)

if CACHE_DIR is not None:
    numba.config.CACHE_DIR = str(CACHE_DIR)

_CACHE = CACHE_DIR is not None


def njit(func: Callable | None = None, **options: Any) -> Any:
    """``numba.njit`` with this package's cache policy (no fastmath, no GIL).

    Results must be bit-for-bit reproducible, so fastmath stays off.
    """
    options.setdefault("cache", _CACHE)
    options.setdefault("fastmath", False)
    options.setdefault("error_model", "numpy")
    options.setdefault("nogil", True)  # a node's executor thread runs while a tick integrates
    if func is None:
        return numba.njit(**options)
    return numba.njit(**options)(func)


class FreeName:
    """A kernel template's free name in the template's own module: the placeholder :func:`specialise` replaces.

    A template module defines each name its templates call but do not own
    (``rhs = FreeName("rhs")``), so the name is defined for readers and
    linters, and a call from plain Python says what is missing.
    """

    __slots__ = ("name",)

    def __init__(self, name: str) -> None:
        self.name = name

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        raise TypeError(f"{self.name!r} is a free name of a kernel template: only a copy made by "
                        f"valve_emulators.jit.specialise can call it")

    def __repr__(self) -> str:
        return f"FreeName({self.name!r})"


def template(*free_names: str) -> Callable[[Callable], Callable]:
    """Declare a function a kernel template whose ``free_names`` :func:`specialise` binds (a decorator).

    The function is left as it is (plain Python, never compiled itself);
    :func:`specialise` compiles copies of it and refuses bindings that do not
    match ``free_names``.
    """

    def declare(func: Callable) -> Callable:
        func.__free_names__ = tuple(free_names)  # type: ignore[attr-defined]
        return func

    return declare


def free_names(func: Callable) -> tuple[str, ...]:
    """The free names ``func`` declares with :func:`template`; ``TypeError`` if it is not a template."""
    names = getattr(func, "__free_names__", None)
    if names is None:
        raise TypeError(f"{func.__qualname__} is not a kernel template: declare its free names with "
                        f"@valve_emulators.jit.template(...)")
    return names


def _globals_read(code: _pytypes.CodeType) -> set[str]:
    """The global names ``code`` (and any code nested in it) reads."""
    names = {ins.argval for ins in dis.get_instructions(code) if ins.opname == "LOAD_GLOBAL"}
    for const in code.co_consts:
        if isinstance(const, _pytypes.CodeType):
            names |= _globals_read(const)
    return names


def _defined(scope: Mapping[str, Any], name: str) -> bool:
    """``name`` has a value a compiled copy can use: defined, and not a free name or a template itself."""
    if name not in scope:
        return hasattr(builtins, name)
    value = scope[name]
    return not isinstance(value, FreeName) and not hasattr(value, "__free_names__")


def check_bindings(template: Callable, bindings: Mapping[str, Any]) -> None:
    """``TypeError`` unless ``bindings`` binds exactly the free names ``template`` declares.

    Refused as well: a declared name the template never reads, and a global
    it reads that is not declared and has no usable value in its module
    (undefined, a :class:`FreeName`, another template). Numba would report
    those only at the first call of the compiled copy, far from their cause.
    """
    declared = set(free_names(template))
    read = _globals_read(template.__code__)
    problems = []
    if missing := sorted(declared - set(bindings)):
        problems.append(f"no binding for {', '.join(missing)}")
    if extra := sorted(set(bindings) - declared):
        problems.append(f"bindings for names it does not declare: {', '.join(extra)}")
    if unread := sorted(declared - read):
        problems.append(f"declares free names it never reads: {', '.join(unread)}")
    if unbound := sorted(n for n in read - declared if not _defined(template.__globals__, n)):
        problems.append(f"reads names neither declared free nor defined in {template.__module__}: "
                        f"{', '.join(unbound)}")
    if problems:
        raise TypeError(f"cannot specialise {template.__qualname__}: {'; '.join(problems)}")


def specialise(template: Callable, tag: str, **bindings: Any) -> Any:
    """Compile a copy of ``template`` whose free names (:func:`template`) are ``bindings``.

    Numba cannot cache a function that receives another jitted function as
    an argument, nor a closure over one. A template written against a global
    name (``rhs``) and re-bound per model keeps every call direct (inlinable)
    and cacheable: each copy gets its own qualified name, hence its own cache
    entry. The bindings must match the names the template declares
    (:func:`check_bindings`): a wrong or missing one is refused here.
    """
    check_bindings(template, bindings)
    namespace = dict(template.__globals__)
    namespace.update(bindings)
    name = f"{template.__name__}__{tag}"
    clone = _pytypes.FunctionType(
        template.__code__, namespace, name, template.__defaults__, template.__closure__
    )
    clone.__qualname__ = name
    clone.__module__ = template.__module__
    clone.__doc__ = template.__doc__
    return njit(clone)
