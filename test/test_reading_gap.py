"""The host observer's reading-gap check needs no reading times from the backend."""

from dataclasses import replace

import numpy as np
import pytest

from tendon_actuator_driver.runtime.control_loop import ControlLoop
from tendon_actuator_driver.runtime.params import default_settings
from tendon_actuator_sim.sim_backend import SimBackend


class GappyBackend(SimBackend):
    """The sim, whose readings are marked invalid over a window; no `reading_time`."""

    def __init__(self, gap_from: float, gap_to: float) -> None:
        super().__init__(['a'], dt=1e-3, slack=[0.012], seed=3)
        self.gap = (gap_from, gap_to)

    def read(self):
        s = super().read()
        assert len(s.reading_time) == 0  # what this test is about
        if self.gap[0] <= s.stamp < self.gap[1]:
            s.valid = np.zeros(self.n, dtype=bool)
        return s


@pytest.mark.parametrize('gap', [0.25])
def test_a_gap_across_the_taut_impact_unreferences_the_length(gap):
    # From 12 mm of slack at 100 N the spool runs at 24 rad/s into the taut tendon at
    # 0.16 s; the
    # readings stop for `gap` across that impact: the velocity predicts 6 rad, the
    # spool turns 2.5 and stops, and the nearest alias is a turn off.
    be = GappyBackend(0.13, 0.13 + gap)
    be.open()
    try:
        loop = ControlLoop(be, [replace(default_settings(), control_location='host')])
        loop.activate()
        loop.on_state = lambda snap: None
        loop.step()
        assert loop.set_length_reference(0, 0.0) is None
        assert loop.enable(0, True) is None and loop.command(0, 100.0) is None
        for _ in range(int(round(0.6 / loop.period))):
            loop.step()
        snap = loop.snapshot()
        truth = float(be.plant.tendon_length[0])
        if snap.length_referenced[0]:  # then it must be right, not a turn off
            assert snap.length[0] == pytest.approx(truth, abs=1e-3)
        assert not snap.length_referenced[0], (snap.length[0], truth)
        assert 'reading gap' in loop.length_status[0]
    finally:
        be.close()
