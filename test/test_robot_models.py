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


@pytest.mark.parametrize('config', [c for _, c, _, _ in SHIPPED])
def test_each_yaml_gives_the_observer_the_sim_plant_s_spool(config):
    """Issue 25, item 4: ks_slope = a / (2 rs), the plant's radius growth a on rs."""
    from tendon_actuator_driver.core.plant import PlantParams
    from tendon_actuator_driver.runtime.params import ACTUATOR_PARAMS
    plant = PlantParams()
    default = {p.name: p.default for p in ACTUATOR_PARAMS}
    params = robot_yaml(config)
    for n in params['actuators']:
        radius = params[n].get('spool_radius', default['spool_radius'])
        assert radius == plant.spool_radius
        assert params[n].get('ks_slope', default['ks_slope']) == pytest.approx(
            plant.radius_growth / (2.0 * plant.spool_radius), rel=1e-4)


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


def test_a_model_s_own_actuators_are_refused_by_name_or_stripped(tmp_path):
    """Issue 25, item 5: a `<position kp=50>` servo in the user's file held the elbow."""
    with open(model_path('elbow')) as f:
        xml = f.read().replace('</mujoco>', '<actuator><position name="servo" joint="elbow" '
                               'kp="50"/><motor joint="elbow"/></actuator></mujoco>')
    path = tmp_path / 'elbow_with_servo.xml'
    path.write_text(xml)
    with pytest.raises(RobotModelError, match=r"actuators of its own \(servo, #1 \(on elbow\)"
                       r"\).*sim.strip_actuators"):
        load_model(str(path), ['biceps', 'triceps'])
    model = load_model(str(path), ['biceps', 'triceps'], strip_actuators=True)
    assert model.nu == 2
    # Stripped, the servo no longer holds the forearm: with slack tendons it falls.
    twin = RobotTwin(model, ['biceps', 'triceps'], slack=0.05)
    for _ in range(300):
        twin.step(np.zeros(2))
    assert twin.joint_positions[0] < -1.0
