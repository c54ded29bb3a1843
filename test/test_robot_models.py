"""The shipped robot models and their YAML files (issue 13, item 2)."""

import os

import numpy as np
import pytest
import yaml

mujoco = pytest.importorskip('mujoco')

from tendon_actuator_driver.core.controller import TensionController, TUNED  # noqa: E402
from tendon_actuator_sim import hand_model  # noqa: E402
from tendon_actuator_sim.robot import (MODELS_DIR, RobotModelError, RobotTwin,  # noqa: E402
                                       load_model, model_path)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Each shipped model, its YAML, and what the issue asks of it: joints and tendons.
SHIPPED = [('elbow', 'elbow.yaml', 1, 2), ('wrist', 'wrist.yaml', 2, 4),
           ('hand16', 'hand16.yaml', 8, 16)]


def robot_yaml(name):
    with open(os.path.join(ROOT, 'config', name)) as f:
        return yaml.safe_load(f)['/**']['ros__parameters']


@pytest.mark.parametrize('model, config, joints, tendons', SHIPPED)
def test_each_yaml_drives_every_tendon_of_its_model(model, config, joints, tendons):
    params = robot_yaml(config)
    assert params['sim.model'] == model
    names = params['actuators']
    driven = [params.get(n, {}).get('sim.tendon') or n for n in names]
    twin = RobotTwin(model, driven)
    assert len(twin.joint_names) == joints and twin.n == tendons
    assert twin.model.ntendon == tendons          # none left undriven
    # Every tendon moves some joint, and every joint is moved by some tendon.
    arms = np.abs(twin.moment_arms())
    assert (arms.max(axis=1) > 0.004).all()
    assert (arms.max(axis=0) > 0.004).all()
    # Ids are distinct, so the same file runs the driver's emulated boards too.
    ids = [params[n]['node_id'] for n in names]
    assert sorted(ids) == list(range(1, tendons + 1))


def test_the_elbow_s_actuators_are_those_of_two_actuators_yaml():
    assert robot_yaml('two_actuators.yaml')['actuators'] == robot_yaml('elbow.yaml')['actuators']


def test_the_shipped_hand_is_what_its_generator_writes():
    with open(os.path.join(MODELS_DIR, 'hand16.xml')) as f:
        assert f.read() == hand_model.hand_mjcf()
    with open(os.path.join(ROOT, 'config', 'hand16.yaml')) as f:
        assert f.read() == hand_model.hand_yaml()


@pytest.mark.parametrize('model, config, joints, tendons', SHIPPED)
def test_random_tensions_keep_every_model_stable_within_limits(model, config, joints,
                                                               tendons):
    params = robot_yaml(config)
    names = params['actuators']
    twin = RobotTwin(model, [params[n].get('sim.tendon') or n for n in names], seed=1,
                     slack=0.005)
    control = TensionController(twin.n, TUNED)
    rng = np.random.default_rng(0)
    lo, hi = twin.model.jnt_range[:, 0], twin.model.jnt_range[:, 1]
    on = np.ones(twin.n, dtype=bool)
    for k in range(3000):
        if k % 500 == 0:
            setpoint = rng.uniform(20.0, 80.0, twin.n)
        duty = control.update(setpoint, twin.plant.tension, twin.plant.spool_velocity * 0.004,
                              on, 1e-3)
        twin.step(duty)
        q = twin.joint_positions
        assert np.isfinite(q).all() and np.isfinite(twin.plant.tension).all()
        assert ((q > lo - 0.05) & (q < hi + 0.05)).all(), (k, q)
        if k > 300:
            assert twin.plant.tension.max() < 150.0


def test_bad_models_and_tendons_are_refused_with_what_is_wrong(tmp_path):
    with pytest.raises(RobotModelError, match="no shipped model 'nope'.*elbow"):
        model_path('nope')
    with pytest.raises(RobotModelError, match='not found'):
        model_path(str(tmp_path / 'missing.xml'))
    bad = tmp_path / 'bad.xml'
    bad.write_text('<mujoco><worldbody><body></mujoco>')
    with pytest.raises(RobotModelError, match='cannot load'):
        load_model(str(bad), [])
    with pytest.raises(RobotModelError, match="no tendon 'forearm'.*biceps, triceps"):
        load_model(model_path('elbow'), ['biceps', 'forearm'])
    with pytest.raises(RobotModelError, match='same tendon'):
        load_model(model_path('elbow'), ['biceps', 'biceps'])
