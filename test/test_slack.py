"""Slack take-up: the routine in the loop, the service on the node, and the study."""

from __future__ import annotations

import pytest
from conftest import StateWatcher

from tendon_actuator_driver.runtime.control_loop import MODE_PRETENSION, MODE_TENSION, ControlLoop
from tendon_actuator_driver.runtime.params import default_settings
from tendon_actuator_sim import slack_study
from tendon_actuator_sim.sim_backend import SimBackend


def test_pretension_takes_up_slack_gently_and_sets_the_reference():
    backend = SimBackend(['a'], dt=1e-3, seed=4, slack=[0.01])
    backend.open()
    loop = ControlLoop(backend, [default_settings()])
    loop.activate()
    loop.step()
    assert loop.start_pretension(0) is None
    peak = 0.0
    while loop.modes[0] == MODE_PRETENSION and loop.time < 12.0:
        loop.step()
        peak = max(peak, backend.plant.tension[0])
    result = loop.pretension_result(0)
    assert result.startswith('ok'), result
    assert loop.modes[0] == MODE_TENSION
    # 10 mm at 5 mm/s: about two seconds, and no hard jolt on going taut.
    assert 1.5 < loop.time < 3.5 and peak < 20.0
    assert loop.observer.length[0] == pytest.approx(0.0, abs=1e-4)
    for _ in range(1000):
        loop.step()
    assert backend.plant.tension[0] == pytest.approx(5.0, abs=1.5)
    assert loop.length_status[0].startswith('referenced by pretension')


def test_pretension_gives_up_on_a_tendon_that_never_goes_taut():
    backend = SimBackend(['a'], dt=1e-3, seed=4, slack=[0.5])
    backend.open()
    settings = default_settings()
    settings.pretension_timeout = 0.5
    loop = ControlLoop(backend, [settings])
    loop.activate()
    loop.step()
    loop.start_pretension(0)
    for _ in range(700):
        loop.step()
    assert loop.pretension_result(0).startswith('failed')
    assert loop.snapshot() is None or loop.snapshot().duty[0] == 0.0
    assert not loop.length_status[0].startswith('referenced')


def test_study_shows_delay_and_overestimate_gone(tmp_path):
    assert slack_study.main(['--out', str(tmp_path), '--no-plots']) == 0
    text = (tmp_path / 'results.md').read_text()
    assert 'PASS' in text


def test_pretension_service(node_process, client):
    rclpy = pytest.importorskip('rclpy')  # noqa: F841
    from std_srvs.srv import Trigger
    from tendon_actuator_msgs.msg import ActuatorState
    node_process('sim', params={'actuators': ['a'], 'a.sim.slack': 0.008, 'sim.seed': 2,
                                'a.initial_length': 0.12, 'enable_on_activate': False})
    w = StateWatcher(client, ['a'])
    w.wait_measured()
    r = client.call(Trigger, '/a/pretension', Trigger.Request(), timeout=15.0, resend=0)
    assert r.success, r.message
    m = w.wait_state('a', lambda m: m.length_referenced, 2.0, 'referenced')
    assert m.mode == ActuatorState.MODE_TENSION and m.tension_command == 5.0
    assert m.tendon_length == pytest.approx(0.12, abs=5e-4)


def test_study_length_check_is_two_sided(tmp_path):
    # Reproduction: an under-read of 0.79 mm at 300 N (uncalibrated Ks) passed the check.
    import numpy as np
    t = np.arange(0.0, slack_study.END_AT, 1e-3)
    tension = np.where(t >= slack_study.STEP_AT, 300.0, 0.0)
    delay_shift = np.where(t >= slack_study.STEP_AT + 0.2, 300.0, 0.0)
    before = [slack_study.Run(300.0, 0.01, t, delay_shift,
                              np.where(t >= slack_study.STEP_AT, 8e-3, 0.0))]

    def after(error):
        return [slack_study.Run(300.0, 0.01, t, tension, np.where(t >= 2.5, error, 0.0))]
    assert slack_study.write_report(before, after(-0.2e-3), tmp_path, plots=False)
    assert not slack_study.write_report(before, after(-0.79e-3), tmp_path, plots=False)
    assert not slack_study.write_report(before, after(+0.79e-3), tmp_path, plots=False)
