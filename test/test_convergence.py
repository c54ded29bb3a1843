"""The plant's integration step: halving it changes no reported figure by much.

At `table_fit`'s fitted bench (little viscous friction) where the spool sticks after a
step depended on the 1 ms step by up to a point of steady error (issue 24); the
simulations that report figures integrate each control period in SIM_SUBSTEPS steps,
and halving that step must change no cell of table_fit's (rise times of PID and FF-PID
at 50-300 N, steady errors) by more than 2 ms or 0.1 point.
"""

import numpy as np

from tendon_actuator_sim import reproduce, table_fit

#: table_fit's fitted values at seed 1 (doc/science.md).
FITTED = dict(kp=0.007885, ki=0.006559, kd=0.0, current_gain=4.042,
              viscous_friction=1.453e-5)


def test_halving_the_step_changes_no_figure(monkeypatch):
    n = reproduce.SIM_SUBSTEPS
    [a] = table_fit.evaluate([FITTED], 1)
    monkeypatch.setattr(reproduce, 'SIM_SUBSTEPS', 2 * n)
    [b] = table_fit.evaluate([FITTED], 1)
    for name in ('PID', 'FF-PID'):
        assert np.max(np.abs(b.rise[name] - a.rise[name])) <= 2e-3, (a.rise, b.rise)
        assert np.max(np.abs(b.sse[name] - a.sse[name])) <= 1e-3, (a.sse, b.sse)
