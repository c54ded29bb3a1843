"""The sim says when it does not keep up with real time (issue 22, item 5: reporting).

An injected slow step (a backend whose every cycle costs a set wall time on a clock of
the test's own) instead of a CPU hog: the achieved real-time factor over the last second
is in the diagnostics' values, and the simulation's own status on /diagnostics
(`<node>: simulation`) is WARN below 0.95 of the factor asked for and ERROR below 0.5,
where nothing said a simulated backend was behind.
"""

import pytest

from tendon_actuator_driver.runtime.control_loop import ControlLoop
from diagnostic_msgs.msg import DiagnosticStatus

from tendon_actuator_driver.runtime.diagnostics import deadline_health, real_time_status
from tendon_actuator_driver.runtime.params import default_settings
from tendon_actuator_sim.realtime import RealTimeMeter
from tendon_actuator_sim.sim_backend import SimBackend


class SlowSim(SimBackend):
    """The bench sim, each control period costing `cost` s of the test's wall clock."""

    def __init__(self, cost):
        super().__init__(['a', 'b'], dt=1e-3, slack=[0.0, 0.0], seed=0)
        self.wall, self.cost = 0.0, cost
        self.meter = RealTimeMeter(clock=lambda: self.wall)

    def _drive(self, duty):
        super()._drive(duty)
        self.wall += self.cost


@pytest.mark.parametrize('cost, level, factor', [
    (1.0e-3, 'ok', '1.000'),      # on time
    (1.02e-3, 'ok', '0.980'),     # 2 % behind: within the margin
    (1.5e-3, 'warn', '0.667'),    # the hand16 twin under load ran at 0.3-0.7x
    (2.5e-3, 'error', '0.400'),
])
def test_the_achieved_real_time_factor_sets_the_diagnostics_level(cost, level, factor):
    sim = SlowSim(cost)
    sim.open()
    loop = ControlLoop(sim, [default_settings()] * 2)
    loop.activate()
    for _ in range(int(1.5 / cost)):      # 1.5 s of the test's wall clock
        loop.step()
    status = real_time_status('/n', loop)
    assert status.name == '/n: simulation' and status.hardware_id == 'simulation'
    assert status.level == {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
                            'error': DiagnosticStatus.ERROR}[level], status.message
    if level != 'ok':
        assert 'x over the last second (asked 1x)' in status.message
    values = {kv.key: kv.value for kv in status.values}
    assert float(values['real-time factor, last 1 s']) == pytest.approx(float(factor),
                                                                        abs=0.003)
    # The actuators' own statuses say their own state, not the simulation's.
    assert deadline_health(loop)[0] == 'ok'
    value = sim.diagnostics()[0]['sim real-time factor, last 1 s']
    assert float(value) == pytest.approx(float(factor), abs=0.003)


def test_the_meter_counts_a_stall_up_to_the_moment_it_is_asked():
    now = [0.0]
    meter = RealTimeMeter(clock=lambda: now[0])
    assert meter.factor() is None
    for k in range(2000):                  # 2 s at real time
        now[0] = k * 1e-3
        meter.tick(k * 1e-3)
    assert meter.factor() == pytest.approx(1.0, abs=0.01)
    now[0] += 0.5                          # stalled for half a second since
    assert 0.45 < meter.factor() < 0.6     # over 1-1.1 s: its marks are 0.1 s apart
    now[0] += 5.0                          # stopped (deactivated) for longer than a window
    meter.tick(2.0)
    assert meter.factor() is None          # measured anew, not as 0
