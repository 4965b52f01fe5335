"""The short fault matrix: the fastest, most important rows of tests/reliability/matrix.py
(the whole matrix is ``bench/fault_matrix.py``, which writes docs/RELIABILITY.md).

Each row flies a fresh daemon + sim, injects the fault and judges ground truth and modes on
the sim clock with the row's stated bound (see the row's ``expected``)."""

from __future__ import annotations

import asyncio

import pytest

from tests.reliability.matrix import FAILS_SAFE, KEEPS_FLYING, ROWS, NotARow, Size, decide, run_row

pytestmark = pytest.mark.timeout(150)

SHORT = [r for r in ROWS if r.short]
assert SHORT, "no short rows"


@pytest.mark.parametrize("row", SHORT, ids=[r.name for r in SHORT])
def test_fault_row(row):
    res = asyncio.run(run_row(row))
    print(f"matrix {row.name}: passed={res.passed} t_safe={res.t_safe_s} {res.detail} reasons={res.reasons}")
    assert res.injected and res.passed, f"{row.fault}: expected {row.expected}; got: {res.detail}"


def test_every_row_is_injected_or_says_what_it_needs():
    for r in ROWS:
        assert (r.run is None) == bool(r.needs), r.name
        assert r.expected and r.how and r.fault, r.name


def test_degraded_link_rows_have_one_outcome_on_each_side_of_each_bound():
    """The delay and loss rows are decided by decide() against the configured bounds, and for
    each bound there is a row inside it and a row beyond it."""
    decided = [r for r in ROWS if r.outcome is not None]
    assert {r.name for r in decided} >= {"telemetry_delay_30ms", "telemetry_delay_200ms", "packet_loss_1_of_2",
                                         "packet_loss_5_of_6", "packet_loss_29_of_30"}
    sides: dict[str, set[str]] = {}
    for r in decided:
        for part in r.outcome.rule.split("; "):
            bound = next(w for w in part.split() if w.startswith("failsafe."))
            sides.setdefault(bound, set()).add("beyond" if ">=" in part else "inside")
        assert r.expected.startswith(r.outcome.kind), r.name
    assert all(v == {"inside", "beyond"} for v in sides.values()), sides


def test_outcome_rule():
    inside = Size("gap", 0.1, "failsafe.x_s", 0.3, "x")
    beyond = Size("gap", 0.7, "failsafe.y_s", 0.3, "y")
    assert decide([inside]).kind == KEEPS_FLYING and decide([inside]).reason is None
    assert decide([inside, beyond]).kind == FAILS_SAFE and decide([inside, beyond]).reason == "y"
    assert decide([beyond, Size("gap", 9.0, "failsafe.z_s", 1.0, "z")]).reason == "y"  # the first beyond decides
    with pytest.raises(NotARow, match="within a factor 2"):
        decide([Size("gap", 0.4, "failsafe.x_s", 0.3, "x")])  # 0.4 vs 0.3: could go either way
