"""The fit of the paper's unknowns to Tables 4 and 5: residuals per cell, the finding."""

import numpy as np
import pytest

from tendon_actuator_sim import reproduce, table_fit


@pytest.fixture(autouse=True)
def coarse(monkeypatch):
    """Run one integration step per period.

    These check the search and the report, not the figures (test/test_convergence.py
    checks SIM_SUBSTEPS), and the CI budget is tight.
    """
    monkeypatch.setattr(reproduce, 'SIM_SUBSTEPS', 1)


def test_search_never_worsens_and_reports_every_cell():
    first, best = table_fit.fit(seed=2, rounds=1, candidates=6, log=lambda s: None)
    assert best.cost() <= first.cost()
    res = best.residuals()
    assert res.shape == (24,) and np.all(np.isfinite(res))
    np.testing.assert_allclose(best.cost(), np.sum(res ** 2))
    text, holds = table_fit.report(first, best)
    assert text.count('\n| ') == 7 and 'residual' in text  # header + 6 setpoints
    assert ('HOLDS' in text) == holds or 'DOES NOT HOLD' in text


def test_residuals_are_zero_on_the_papers_own_numbers():
    sp = table_fit.SETPOINTS
    ev = table_fit.Evaluation(
        {}, {n: np.array([table_fit.PAPER_RISE_MS[r][k] for r in sp]) * 1e-3
             for k, n in enumerate(('PID', 'FF-PID'))},
        {n: np.array([table_fit.PAPER_SSE_PCT[r][k] for r in sp]) * 1e-2
         for k, n in enumerate(('PID', 'FF-PID'))})
    np.testing.assert_allclose(ev.residuals(), 0.0, atol=1e-12)
    ev.rise['PID'][0] *= 1.5
    np.testing.assert_allclose([ev.residuals()[0], ev.cost()], [0.5, 0.25], rtol=1e-9)


def test_over_seeds_each_cell_is_the_mean_with_its_spread():
    start = {name: v[0] for name, v in table_fit.UNKNOWNS.items()}
    [both] = table_fit.evaluate([start], [1, 2])
    [one] = table_fit.evaluate([start], 1)
    for name in ('PID', 'FF-PID'):
        lo, hi = both.sse_spread[name]
        assert np.all(lo <= both.sse[name]) and np.all(both.sse[name] <= hi)
        assert np.any(lo < hi)  # two slack draws: the cells differ
    assert one.sse_spread is None
    text, _ = table_fit.report(both, both)
    assert text.count(' (') >= 24  # a range beside every cell
