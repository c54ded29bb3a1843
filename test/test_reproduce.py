"""The reproduction meets every done-when criterion, and its command writes its report."""

import os

import numpy as np
import pytest

from tendon_actuator_driver.core.plant import PlantParams
from tendon_actuator_sim import reproduce


@pytest.fixture(scope='module')
def runs():
    # One integration step per period (the CI budget): the criteria, not the documented
    # figures, which use SIM_SUBSTEPS (test/test_convergence.py checks its step).
    params = PlantParams()
    kept, reproduce.SIM_SUBSTEPS = reproduce.SIM_SUBSTEPS, 1
    try:
        ol = reproduce.open_loop(params, seed=11)
        cl = reproduce.closed_loop(params, seed=12, kff=ol.fit.kff, repeats=2)
        ob = reproduce.observer_test(params, seed=13, kff=ol.fit.kff)
    finally:
        reproduce.SIM_SUBSTEPS = kept
    return ol, cl, ob


def test_open_loop_is_proportional_with_slack_delays(runs):
    ol, _, _ = runs
    assert ol.fit.r_squared >= 0.99
    np.testing.assert_allclose(ol.fit.kff, 1.0 / ol.fit.slope)
    assert all(0.1 <= d <= 0.5 for d in ol.delays)
    assert np.all(np.diff(ol.steady) > 0.0)


def test_ff_pid_has_lower_steady_state_error_from_100_n(runs):
    _, cl, _ = runs
    for i, r in enumerate(reproduce.SETPOINTS):
        pid = cl.metrics['PID'][i][0].steady_state_error
        ff = cl.metrics['FF-PID'][i][0].steady_state_error
        if r >= 100.0:
            assert ff < pid, f'{r} N: FF-PID {ff:.3%} vs PID {pid:.3%}'


def test_observer_error_and_early_overestimate(runs):
    _, _, ob = runs
    assert ob.rms_taut_start < 0.5e-3
    assert ob.rms_slack_start_rereferenced < 0.5e-3
    assert ob.overestimate_slack_start >= 2e-3
    # The over-estimate is the slack the spool reeled in before the load moved.
    np.testing.assert_allclose(ob.overestimate_slack_start, ob.slack, rtol=0.1)


@pytest.mark.parametrize('index', range(len(reproduce.SETPOINTS)))
def test_simulated_tuned_is_below_the_papers_bench_ff_pid_figures(runs, index):
    _, cl, _ = runs
    r = reproduce.SETPOINTS[index]
    paper_rise, paper_sse = (reproduce.PAPER_RISE_MS[r][1] * 1e-3,
                             reproduce.PAPER_SSE_PCT[r][1] * 1e-2)
    for m in cl.metrics['TUNED'][index]:
        assert m.rise_time <= 0.3 and m.rise_time < paper_rise
        assert m.steady_state_error <= 0.01 and m.steady_state_error < paper_sse
        assert m.overshoot <= 0.05


def test_evaluate_reports_every_criterion_passing(runs):
    criteria = reproduce.evaluate(*runs)
    assert len(criteria) == 4
    assert all(ok for _, ok, _ in criteria), criteria


def test_command_writes_results_and_figures(tmp_path, capsys):
    out = tmp_path / 'rep'
    # One integration step per period (the CI budget); the documented figures use
    # SIM_SUBSTEPS, whose step test/test_convergence.py checks.
    assert reproduce.main(['--out', str(out), '--repeats', '1', '--seed', '3',
                           '--substeps', '1']) == 0
    text = (out / 'results.md').read_text()
    assert text.count('**PASS**') == 4 and '**FAIL**' not in text
    assert 'Table 4' in text and 'Table 5' in text
    for name in ('fig10_open_loop.png', 'fig11_steady_state.png', 'fig12_pid.png',
                 'fig13_ff_pid.png', 'fig14_observer.png'):
        assert os.path.getsize(out / name) > 1000
    assert 'PASS' in capsys.readouterr().out
