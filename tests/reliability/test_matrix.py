"""The short fault matrix: the fastest, most important rows of tests/reliability/matrix.py
(the whole matrix is ``bench/fault_matrix.py``, which writes docs/RELIABILITY.md).

Each row flies a fresh daemon + sim, injects the fault and judges ground truth and modes on
the sim clock with the row's stated bound (see the row's ``expected``)."""

from __future__ import annotations

import asyncio

import pytest

from tests.reliability.matrix import ROWS, run_row

pytestmark = pytest.mark.timeout(150)

SHORT = [r for r in ROWS if r.short]


@pytest.mark.parametrize("row", SHORT, ids=[r.name for r in SHORT])
def test_fault_row(row):
    res = asyncio.run(run_row(row))
    print(f"matrix {row.name}: passed={res.passed} t_safe={res.t_safe_s} {res.detail} reasons={res.reasons}")
    assert res.injected and res.passed, f"{row.fault}: expected {row.expected}; got: {res.detail}"


def test_every_row_is_injected_or_says_what_it_needs():
    for r in ROWS:
        assert (r.run is None) == bool(r.needs), r.name
        assert r.expected and r.how and r.fault, r.name
