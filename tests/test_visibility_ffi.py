"""Runs tests/support/ffi_cases/visibility.py: every bad input raises the stated project exception."""

from __future__ import annotations

import re

import pytest

from support.ffi_cases.visibility import CASES


@pytest.mark.parametrize("name,call,exc,pattern", CASES, ids=[c[0] for c in CASES])
def test_ffi_case(name, call, exc, pattern) -> None:
    with pytest.raises(exc) as info:
        call()
    assert isinstance(info.value, ValueError)
    assert re.search(pattern, str(info.value)), f"{name}: {info.value}"
