"""`identify BAG`: a twin fitted to a bench run, tested on runs with hidden parameters.

Each bench run is a `Plant` with perturbed parameters (stiffness, driver gain, viscous
and Coulomb friction, slack, load-cell noise) driven open loop by duty holds and steps,
written to a bag as the recorder writes one: `/a/state` ActuatorState at the driver's
default 100 Hz (the stamp is the sensor reading's, the duty the one then sent to the
motor for the next period), `/a/tension_command`, our `Rosbag2Writer`. The tension is
what the driver reports: the noisy, delayed load-cell voltage through its nominal gain
and offset. `identify.main` fits the bag in this process; every identified value must be
within 10 % of the hidden one, and the sim built by the real node's factory from the
written YAML (`a.sim.plant_file`), driven by the bag's duty, must reproduce the bag's
tension within 3 % RMS of the median step.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('tendon_actuator_msgs.msg')
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from tendon_actuator_driver.core.errors import ConfigurationError  # noqa: E402
from tendon_actuator_driver.core.plant import Plant, PlantParams  # noqa: E402
from tendon_actuator_driver.lab import bag, identify  # noqa: E402

BASE_NS = 1_700_000_000_000_000_000
DT = 1e-3
EVERY = 10  # plant steps per published state: 100 Hz
STATE = 'tendon_actuator_msgs/msg/ActuatorState'
#: (duty, seconds): from rest, steps up and down to 0.40 duty, back to rest.
HOLDS = [(0.0, 0.5), (0.15, 1.5), (0.30, 1.5), (0.40, 1.5), (0.25, 1.5), (0.10, 1.5),
         (0.20, 1.5), (0.35, 1.5), (0.0, 1.0)]
NOMINAL = PlantParams()
#: Hidden benches: each fitted field scaled away from the default the fit starts from.
BENCHES = {
    'stiff_weak_driver': (dict(spring_stiffness=1.25, current_gain=0.8, viscous_friction=1.3,
                               coulomb_friction=0.7, load_cell_noise=1.5), 0.010),
    'soft_strong_driver': (dict(spring_stiffness=0.8, current_gain=1.2, viscous_friction=0.75,
                                coulomb_friction=1.4, load_cell_noise=0.7), 0.007),
}


def hidden_params(scales) -> PlantParams:
    return dataclasses.replace(NOMINAL, **{k: getattr(NOMINAL, k) * v for k, v in scales.items()})


def write_bench_bag(path: Path, params: PlantParams, slack: float, seed: int,
                    holds=HOLDS) -> None:
    """One open-loop run of the hidden plant, as the recorder writes the driver's states."""
    u = np.concatenate([np.full(int(round(d / DT)), v) for v, d in holds])
    plant = Plant(1, params, dt=DT, seed=seed, slack=slack)
    with bag.Rosbag2Writer(path) as writer:
        writer.add_topic('/a/state', STATE, bag.message_definition(STATE))
        writer.add_topic('/a/tension_command', 'std_msgs/msg/Float64',
                         bag.message_definition('std_msgs/msg/Float64'))
        writer.write('/a/tension_command', serialize_message(Float64(data=0.0)), BASE_NS)
        for j in range(u.size):
            if j % EVERY == 0:
                s = plant.sensors()
                stamp = BASE_NS + j * 1_000_000
                m = msgs.ActuatorState(
                    name='a', measured=True,
                    mode=msgs.ActuatorState.MODE_OPEN_LOOP if u[j] else 0,
                    tension=100.0 * (float(s.load_cell_v[0]) - 0.5), duty=float(u[j]),
                    motor_current=float(s.motor_current[0]),
                    spool_angle=float(plant.spool_angle[0]),
                    spool_angle_raw=float(s.hall_angle[0]),
                    tendon_length=float(plant.tendon_length[0]), length_referenced=True)
                m.header.frame_id = 'a'
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                writer.write('/a/state', serialize_message(m), stamp + 150_000)
            plant.step(np.array([u[j]]))


@pytest.fixture(scope='module', params=sorted(BENCHES))
def identified(request, tmp_path_factory):
    """A hidden bench's bag, identify's exit status, its YAML, its plot, the truth."""
    scales, slack = BENCHES[request.param]
    params = hidden_params(scales)
    root = tmp_path_factory.mktemp(request.param)
    write_bench_bag(root / 'bench', params, slack, seed=len(request.param))
    code = identify.main(['identify', str(root / 'bench'), '--out', str(root / 'plant.yaml'),
                          '--plot', str(root / 'fit.png')])
    return code, root, params, slack


def test_each_hidden_parameter_is_identified_within_10_percent(identified):
    code, root, truth, slack = identified
    assert code == 0
    doc = yaml.safe_load((root / 'plant.yaml').read_text())['tendon_actuator_plant']
    assert doc['actuator'] == 'a'
    found = dict(doc['params'], slack=doc['slack'])
    assert sorted(found) == sorted(['spring_stiffness', 'current_gain', 'viscous_friction',
                                    'coulomb_friction', 'load_cell_noise', 'slack'])
    for name, value in found.items():
        hidden = slack if name == 'slack' else getattr(truth, name)
        assert value == pytest.approx(hidden, rel=0.10), name
    # Not the start: the fit moved every perturbed field away from the default.
    for name in ('spring_stiffness', 'current_gain', 'viscous_friction', 'coulomb_friction'):
        assert abs(found[name] / getattr(NOMINAL, name) - 1) > 0.15, name
    assert (root / 'fit.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_the_sim_built_from_the_yaml_reproduces_the_bag(identified):
    """The node's own sim factory reads a.sim.plant_file and matches the bag.

    Driven by the bag's duty, open loop, its load-cell tension follows the bag's within
    3 % RMS of the median step.
    """
    from tendon_actuator_driver.lab.analyze import read_bag
    from tendon_actuator_driver.runtime.node import ActuatorNode
    from tendon_actuator_sim.sim_backend import SimBackendFactory
    code, root, truth, slack = identified
    assert code == 0
    run = identify.run_from_series(read_bag(root / 'bench').series['a'])
    context = rclpy.Context()
    rclpy.init(context=context)
    node = None
    try:
        factory = SimBackendFactory()
        node = ActuatorNode(factory, context=context, parameter_overrides=[
            Parameter('actuators', value=['a']), Parameter('autostart', value=False),
            Parameter('length_store', value=''), Parameter('sim.noise', value=False),
            Parameter('a.sim.plant_file', value=str(root / 'plant.yaml'))])
        sim = factory.create(node, ['a'])
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    sim.open()
    duty, k = identify.duty_grid(run, DT)
    samples = np.empty(duty.size)
    on = np.ones(1, dtype=bool)
    for j in range(duty.size):
        samples[j] = 100.0 * (sim.read().load_cell_v[0] - 0.5)
        sim.write(np.array([duty[j]]), on)
    sim.close()
    rms = float(np.sqrt(np.mean((samples[k] - run.tension) ** 2)))
    step = identify.typical_step(run)
    assert step > 40.0
    assert rms < 0.03 * step, (rms, step)
    # The default sim does not: the fit is what makes the twin match.
    default = identify.simulate([NOMINAL], [0.0095], duty, k, DT)[0]
    assert float(np.sqrt(np.mean((default - run.tension) ** 2))) > 0.1 * step


def test_the_driver_accepts_the_sims_plant_file_parameter(tmp_path):
    """One YAML drives both: the driver ignores a.sim.plant_file by its namespace."""
    from tendon_actuator_driver.main import CanBackendFactory
    from tendon_actuator_driver.runtime.node import ActuatorNode
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = ActuatorNode(CanBackendFactory(), context=context, parameter_overrides=[
            Parameter('actuators', value=['a']), Parameter('autostart', value=False),
            Parameter('length_store', value=''),
            Parameter('a.sim.plant_file', value=str(tmp_path / 'plant.yaml'))])
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_a_bad_plant_file_is_one_clear_error(tmp_path):
    from tendon_actuator_sim.sim_backend import load_plant_file
    bad = tmp_path / 'bad.yaml'
    bad.write_text('tendon_actuator_plant:\n  params: {spring_stifness: 16000}\n')
    with pytest.raises(ConfigurationError, match='unknown plant parameter.*spring_stifness'):
        load_plant_file(str(bad), NOMINAL)
    bad.write_text('tendon_actuator_plant:\n  params: {current_gain: -1}\n')
    with pytest.raises(ConfigurationError, match='current_gain must be positive'):
        load_plant_file(str(bad), NOMINAL)
    with pytest.raises(ConfigurationError, match='cannot be read'):
        load_plant_file(str(tmp_path / 'missing.yaml'), NOMINAL)
    bad.write_text('a: 1\n')
    with pytest.raises(ConfigurationError, match='not a plant file'):
        load_plant_file(str(bad), NOMINAL)


def test_a_run_without_duty_steps_or_a_bag_is_refused(tmp_path, capsys):
    flat = tmp_path / 'flat'
    write_bench_bag(flat, NOMINAL, 0.01, seed=1, holds=[(0.2, 2.0)])
    assert identify.main(['identify', str(flat), '--out', str(tmp_path / 'p.yaml')]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'duty never changes' in err[0]
    assert not (tmp_path / 'p.yaml').exists()
    assert identify.main(['identify', str(tmp_path / 'none'), '--out',
                          str(tmp_path / 'p.yaml')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('identify: ') and 'no such bag' in err[0]


def test_a_bench_inside_the_model_gets_no_warning(identified):
    code, root, truth, slack = identified
    doc = yaml.safe_load((root / 'plant.yaml').read_text())['tendon_actuator_plant']
    assert doc['fit']['warnings'] == []


@pytest.mark.parametrize('misfit', ['none', 'ringing', 'steady'])
def test_the_model_check_names_the_residuals_structure(misfit):
    # A run at 100 Hz whose recorded tension is the simulated one plus the load cell's
    # 0.5 N noise plus, outside the model, ringing after each duty change or an offset
    # per hold (what the fit could not explain).
    t = np.arange(0.0, 12.5, 0.01)
    edges = np.cumsum([d for _, d in HOLDS])[:-1]
    k = np.searchsorted(edges, t, side='right')
    duty = np.array([v for v, _ in HOLDS])[k]
    since = t - np.concatenate(([0.0], edges))[k]
    simulated = 465.0 * duty * (1.0 - np.exp(-since / 0.15))
    extra = {'none': 0.0 * t,
             'ringing': 6.0 * np.exp(-since / 0.4) * np.sin(2 * np.pi * 1.3 * since),
             'steady': np.where(since > 0.6, 3.0 * (-1.0) ** k, 0.0)}[misfit]
    recorded = simulated + extra + 0.5 * np.random.default_rng(1).standard_normal(t.size)
    run = identify.Run('a', t, duty, recorded)
    r = recorded - simulated
    fit = identify.Fit(NOMINAL, 0.009, 0.5, simulated, float(np.sqrt(np.mean(r * r))),
                       identify.typical_step(run), 5)
    warnings = identify.model_check(run, fit)
    if misfit == 'none':
        assert warnings == []
        return
    assert len(warnings) == 2 and 'outside the model' in warnings[0], warnings
    if misfit == 'ringing':
        assert 'mostly transient' in warnings[1] and 'ringing at 1.3' in warnings[1]
        assert 'distrust spring_stiffness and viscous_friction' in warnings[1]
    else:
        assert 'steady holds' in warnings[1] and 'distrust current_gain' in warnings[1]
