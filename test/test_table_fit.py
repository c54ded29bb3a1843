"""The fit of the paper's unknowns to Tables 4 and 5: residuals per cell, the finding."""

import numpy as np

from tendon_actuator_sim import table_fit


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
