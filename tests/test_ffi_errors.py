"""Proof that nothing crosses the FFI boundary of ``sempose._geom`` except results and
``InvalidInputError``: every exposed function and method, fed wrong shapes, dtypes, layouts,
NaN/Inf, degenerate or empty inputs, raises ``InvalidInputError`` (never a panic, a segfault or
another exception).

Structure (table-driven; add a module ``tests/support/ffi_cases/<area>.py`` for new bindings)
--------------------------------------------------------------------------------------------
Every module of ``tests/support/ffi_cases/`` defines two dicts keyed by the public name in
``sempose._geom`` — ``"func"`` for a function, ``"Class"`` for a constructor and
``"Class.method"`` for a method:

``VALID: dict[str, tuple[callable, tuple, dict, set[str]]]``
    ``name -> (fn, args, kwargs, exempt)``: a call that must **succeed**. The test then mutates
    every numpy-array argument (positional by index ``"0"``, ``"1"``, …, keyword by name) in
    turn and requires ``InvalidInputError`` for each mutation kind:
    ``dtype`` (float64 → float32, int64 → float64), ``layout`` (same values, not C-contiguous),
    ``nan`` and ``inf`` (first element; float arrays only), ``empty`` (leading axis 0),
    ``shape`` (last axis one shorter), ``ndim`` (an extra leading axis); and every float scalar
    argument set to NaN (kind ``nan``). ``exempt`` lists ``"<arg>:<kind>"`` pairs that are
    legitimately accepted (e.g. ``"errors:inf"`` where +inf marks a missed target). Use at
    least 2 rows in array arguments so that a strided view is really non-contiguous.

``CASES: dict[str, list[tuple[str, callable, str]]]``
    ``name -> [(kind, thunk, regex), …]``: explicit cases (degenerate values, wrong Python
    types, mismatched lengths, …). ``thunk()`` must raise ``InvalidInputError`` whose message
    matches ``regex`` (``re.search``), which should name the argument (and shape).

Also accepted (the form of ``ffi_cases/visibility.py``): ``CASES: list[tuple[str, callable, type,
str]]`` of ``(label, thunk, exception, regex)``; each case is attributed to the ``_geom`` bindings
its ``thunk`` names (``thunk.__code__.co_names``), and ``exception`` must be
``InvalidInputError`` or a subclass.

Coverage: every public callable of ``sempose._geom`` and of its test-hook submodule
``sempose._geom._testing`` (dev build; keyed by their plain names), and every public method of
its classes, must appear in ``VALID`` or ``CASES`` of some module; an uncovered binding fails
``test_every_binding_is_covered``.
"""

from __future__ import annotations

import importlib
import inspect
import math
import pkgutil
import re

import numpy as np
import pytest

import support.ffi_cases
from sempose import _geom
from sempose._geom import _testing

NAMESPACES = (_geom, _testing)
MODULES = [
    importlib.import_module(f"{support.ffi_cases.__name__}.{m.name}")
    for m in pkgutil.iter_modules(support.ffi_cases.__path__)
]
VALID: dict = {}
CASES: dict = {}


def _referenced_bindings(thunk) -> list[str]:
    """Names of ``_geom`` attributes a thunk refers to (also through one enclosing closure)."""
    code = thunk.__code__
    names = list(code.co_names)
    for cell in thunk.__closure__ or ():
        inner = getattr(cell.cell_contents, "__code__", None)
        if inner is not None:
            names.extend(inner.co_names)
    bound = [n for n in names if any(callable(getattr(ns, n, None)) for ns in NAMESPACES)]
    return [n for n in bound if n != "InvalidInputError"]


for _mod in MODULES:
    for _k, _v in getattr(_mod, "VALID", {}).items():
        assert _k not in VALID, f"{_k} has VALID in two ffi_cases modules"
        VALID[_k] = _v
    _cases = getattr(_mod, "CASES", {})
    if isinstance(_cases, dict):
        for _k, _v in _cases.items():
            CASES.setdefault(_k, []).extend(
                (kind, thunk, rx, _geom.InvalidInputError) for kind, thunk, rx in _v
            )
    else:  # list of (label, thunk, exception, regex)
        for _label, _thunk, _exc, _rx in _cases:
            _names = _referenced_bindings(_thunk) or [_label]
            for _n in _names[:1]:
                CASES.setdefault(_n, []).append(("value", _thunk, _rx, _exc))

KINDS = {"dtype", "layout", "nan", "inf", "empty", "shape", "ndim", "degenerate", "type", "value"}


def public_bindings() -> set[str]:
    names = set()
    for name, obj in [item for ns in NAMESPACES for item in vars(ns).items()]:
        if name.startswith("_") or not callable(obj):
            continue
        if inspect.isclass(obj) and issubclass(obj, BaseException):
            continue
        names.add(name)
        if inspect.isclass(obj):
            names.update(
                f"{name}.{m}" for m in vars(obj) if not m.startswith("_") and callable(getattr(obj, m))
            )
    return names


def test_ffi_case_modules_exist():
    names = {m.__name__.rsplit(".", 1)[-1] for m in MODULES}
    assert {"geometry", "metrics"} <= names, names


def test_every_binding_is_covered():
    missing = sorted(public_bindings() - set(VALID) - set(CASES))
    assert not missing, f"no FFI error case for: {missing} (add them to a module of tests/support/ffi_cases/)"
    unknown = sorted((set(VALID) | set(CASES)) - public_bindings())
    assert not unknown, f"FFI cases name bindings that do not exist: {unknown}"


# ---- mutation sweep over VALID calls -------------------------------------------------------


def _mutations(a: np.ndarray):
    """(kind, mutated array) pairs for one valid array argument."""
    out = []
    if a.dtype == np.float64:
        out.append(("dtype", a.astype(np.float32)))
    elif a.dtype == np.int64:
        out.append(("dtype", a.astype(np.float64)))
    if a.size > 1:
        wide = np.repeat(a, 2, axis=-1) if a.ndim else a
        view = wide[..., ::2]
        assert not view.flags.c_contiguous and np.array_equal(view, a)
        out.append(("layout", view))
    if a.dtype.kind == "f" and a.size:
        for kind, v in (("nan", np.nan), ("inf", np.inf)):
            b = a.copy()
            b.flat[0] = v
            out.append((kind, b))
    if a.ndim:
        out.append(("empty", np.zeros((0,) + a.shape[1:], a.dtype)))
        if a.shape[-1] > 1:
            out.append(("shape", np.ascontiguousarray(a[..., :-1])))
        out.append(("ndim", a[None].copy()))
    return out


def _sweep():
    for name, (_fn, args, kwargs, exempt) in sorted(VALID.items()):
        slots = [(str(i), v) for i, v in enumerate(args)] + list(kwargs.items())
        for slot, value in slots:
            if isinstance(value, np.ndarray):
                muts = _mutations(value)
            elif isinstance(value, float):
                muts = [("nan", math.nan)]
            else:
                continue
            for kind, mutated in muts:
                if f"{slot}:{kind}" in exempt:
                    continue
                yield pytest.param(name, slot, mutated, id=f"{name}-{slot}-{kind}")


@pytest.mark.parametrize("name", sorted(VALID))
def test_valid_call_succeeds(name):
    fn, args, kwargs, exempt = VALID[name]
    assert all(e.split(":")[1] in KINDS for e in exempt), exempt
    fn(*args, **kwargs)


@pytest.mark.parametrize("name, slot, mutated", list(_sweep()))
def test_mutated_argument_raises(name, slot, mutated):
    fn, args, kwargs, _ = VALID[name]
    args, kwargs = list(args), dict(kwargs)
    if slot.isdigit():
        args[int(slot)] = mutated
    else:
        kwargs[slot] = mutated
    with pytest.raises(_geom.InvalidInputError) as info:
        fn(*args, **kwargs)
    assert str(info.value), "the message must not be empty"


# ---- explicit cases ------------------------------------------------------------------------


def _explicit():
    for name, cases in sorted(CASES.items()):
        for i, (kind, thunk, regex, exc) in enumerate(cases):
            yield pytest.param(name, kind, thunk, regex, exc, id=f"{name}-{kind}-{i}")


@pytest.mark.parametrize("name, kind, thunk, regex, exc", list(_explicit()))
def test_explicit_case_raises(name, kind, thunk, regex, exc):
    assert kind in KINDS, kind
    assert issubclass(exc, _geom.InvalidInputError), (
        f"{name}: expected exception {exc} is not InvalidInputError"
    )
    with pytest.raises(exc) as info:
        thunk()
    assert re.search(regex, str(info.value)), f"{str(info.value)!r} does not match {regex!r}"
