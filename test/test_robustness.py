"""The robustness study's claims (doc/science.md): adaptation, seeds, short runs only.

The plant runs at one integration step per control period here (the table's figures use
SIM_SUBSTEPS): these tests check the study's logic and the adaptation's effect, not the
figures, and the CI budget is tight.
"""

import dataclasses

import numpy as np
import pytest

from tendon_actuator_driver.core.plant import PlantParams
from tendon_actuator_sim import reproduce
from tendon_actuator_sim import robustness as rb


@pytest.fixture(autouse=True)
def coarse(monkeypatch):
    monkeypatch.setattr(reproduce, 'SIM_SUBSTEPS', 1)
    monkeypatch.setattr(rb, 'LEARN_TIME', 6.5)


def test_the_adapted_feedforward_corrects_what_fixed_gains_leave():
    # One slack draw, three setpoints, both gain sets in one batch (a warm run each).
    base = PlantParams()
    short = dict(slacks=(0.006,), setpoints=(50.0, 150.0, 300.0))
    chosen = [rb.Case('driver gain -30 %', dataclasses.replace(base, current_gain=3.5),
                      **short),
              rb.Case('kff +30 %', base, kff_factor=1.3, **short)]
    res = rb.run_seed([rb.FIXED, rb.FIXED, rb.TUNED, rb.TUNED], 1, chosen * 2)
    sse = [max(m.steady_state_error for m in true) for true, _ in res]
    over = [max(m.overshoot for m in true) for true, _ in res]
    # Fixed gains: 2-7 % short with a weak driver, overshoot with a high kff.
    assert sse[0] > 0.02 and (sse[1] > 0.02 or over[1] > rb.GOAL_OVERSHOOT), (sse, over)
    # Adapted: within the goal in both.
    assert max(sse[2:]) < rb.GOAL_SSE and max(over[2:]) < rb.GOAL_OVERSHOOT, (sse, over)


def test_the_table_reports_median_and_worst_over_seeds():
    case = rb.Case('nominal', PlantParams(), (0.012,), setpoints=(100.0,))
    seeds = (1, 2, 3, 4, 5)
    [r] = rb.run(rb.TUNED, seeds, warm=False, case_list=[case])
    rise = [d['rise'] for d in r.true_per_seed]
    assert len(rise) == 5 and len(set(rise)) > 1  # the seeds differ: one draw is no figure
    assert r.true['rise'] == max(rise) and r.true_median['rise'] == np.median(rise)
    text = rb.table([r])
    assert f"| nominal | {np.median(rise) * 1e3:.0f} / {max(rise) * 1e3:.0f} |" in text
