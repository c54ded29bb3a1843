"""Each shipped robot model holds a commanded posture under co-contraction (issue 25, 6).

The actuators run their own tension loops (core/controller.py, TUNED gains, noiseless
sensors), so each tendon's tension stays what is asked whatever the joints do: a posture
is then held only if the routing gives the joints positive stiffness under those
tensions. The wrist and the hand are asked for constant tensions, 40 N on every tendon
plus what balances gravity at the posture (the least change from 40 N that does); each
joint is pushed by a torque pulse, and must come back. The elbow's moment arms are
exactly 20 mm at every angle by design (test_robot_physics.py checks it against hand
calculation), so constant tensions leave it neutral: it holds a posture by the joint PD
of its demo client (joint_pd.py), and is pushed and must come back the same way.
"""

import dataclasses

import numpy as np
import pytest

mujoco = pytest.importorskip('mujoco')

from tendon_actuator_driver.core.controller import TensionController, TUNED  # noqa: E402
from tendon_actuator_driver.core.plant import PlantParams  # noqa: E402
from tendon_actuator_sim import hand_model  # noqa: E402
from tendon_actuator_sim.joint_pd import JointPdGains, antagonist_tensions  # noqa: E402
from tendon_actuator_sim.robot import RobotTwin, load_model, model_path  # noqa: E402
from tendon_actuator_sim.sim_backend import NOISE_FIELDS  # noqa: E402

DT = 1e-3
NOISELESS = dataclasses.replace(PlantParams(), **{f: 0.0 for f in NOISE_FIELDS})
K = 1.0 / (1.0 / NOISELESS.spring_stiffness + 1.0 / NOISELESS.tendon_stiffness)
CO_CONTRACTION = 40.0   # N on every tendon


def holding_tensions(model, tendons, q):
    """40 N on every tendon, changed as little as will balance gravity at posture `q`."""
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TENDON, t) for t in tendons]
    jac = np.zeros((model.ntendon, model.nv))
    mujoco.mju_sparse2dense(jac, data.ten_J, model.ten_J_rownnz, model.ten_J_rowadr,
                            model.ten_J_colind)
    arms = -jac[ids]                       # tendon torque = arms.T @ tension
    base = np.full(len(tendons), CO_CONTRACTION)
    need = data.qfrc_bias - arms.T @ base  # what the change of tension must supply
    change = np.linalg.lstsq(arms.T, need, rcond=None)[0]
    return base + change


class Robot:
    """A twin whose actuators run the tension loop, stepped at 1 kHz."""

    def __init__(self, name, tendons, q, tension):
        self.twin = RobotTwin(name, tendons, dt=DT, params=NOISELESS, seed=0,
                              slack=-np.asarray(tension) / K, qpos=np.asarray(q, float))
        self.control = TensionController(len(tendons), TUNED)
        self.on = np.ones(len(tendons), dtype=bool)

    def run(self, setpoint, seconds, push=None):
        plant = self.twin.plant
        for _ in range(int(round(seconds / DT))):
            if push is not None:
                self.twin.data.qfrc_applied[:] = push
            goal = setpoint(self) if callable(setpoint) else setpoint
            self.twin.step(self.control.update(np.asarray(goal, float), plant.tension,
                                               plant.spool_velocity * NOISELESS.spool_radius,
                                               self.on, DT))
        self.twin.data.qfrc_applied[:] = 0.0


def pushed_and_back(robot, setpoint, push):
    """Hold 1 s, push for 0.1 s, let go for 4 s.

    4 s: with the stiffer default gains of issue 24 (kv 19) the hand stays where the push
    left it for about 1.5 s, then comes back (to 44 % of the push after 2 s, 10 % after
    3.5 s); the wrist is back within 1.5 s.

    Returns where it was, how far the push took it, where it came back to, and its
    speed then.
    """
    robot.run(setpoint, 1.0)
    held = robot.twin.joint_positions
    robot.run(setpoint, 0.1, push=push)
    pushed = np.abs(robot.twin.joint_positions - held).max()
    robot.run(setpoint, 4.0)
    return held, pushed, robot.twin.joint_positions, np.abs(robot.twin.joint_velocities).max()


@pytest.mark.parametrize('model, tendons, posture, push', [
    ('wrist', ['fcr', 'fcu', 'ecr', 'ecu'], [0.15, 0.4], 1.0),
    ('hand16', hand_model.tendon_names(), [0.7] * 8, 0.1),
])
def test_constant_co_contraction_holds_a_posture_and_it_comes_back(
        model, tendons, posture, push):
    tension = holding_tensions(load_model(model_path(model), tendons), tendons, posture)
    assert (tension > 10.0).all()
    robot = Robot(model, tendons, posture, tension)
    held, pushed, back, speed = pushed_and_back(robot, tension, push)
    np.testing.assert_allclose(held, posture, atol=0.03)   # holds where it was put
    assert pushed > 0.05                                     # the push moved it
    # And it came back, short of where it was by what the tension loops' friction leaves
    # (about 1 N of tension error over the joints' stiffness at 40 N).
    assert np.abs(back - held).max() < 0.4 * pushed
    assert speed < 0.05


def test_the_elbow_holds_a_posture_by_its_joint_pd_and_comes_back():
    gains = JointPdGains(kp=10.0, kd=0.5, floor=30.0, pretension=10.0, max_tension=250.0)
    target, radius, gravity = 0.6, 0.02, 1.0 * 9.81 * 0.15

    def pd(robot):
        q, qdot = robot.twin.joint_positions[0], robot.twin.joint_velocities[0]
        flexor, extensor = antagonist_tensions(q, qdot, target, radius, gains,
                                               gravity * np.cos(q))
        return [float(flexor), float(extensor)]

    robot = Robot('elbow', ['biceps', 'triceps'], [target], [30.0 + gravity / radius, 30.0])
    held, pushed, back, speed = pushed_and_back(robot, pd, 1.0)
    assert held[0] == pytest.approx(target, abs=0.02)
    assert pushed > 0.05
    assert back[0] == pytest.approx(target, abs=0.02) and speed < 0.05


def test_a_finger_s_flexors_gain_moment_arm_as_it_flexes_and_its_extensors_more():
    """Finger-like routing, yet stiff under co-contraction (hand_model.py says how)."""
    tendons = hand_model.tendon_names()
    arms = {}
    for q in (0.1, 1.0):
        twin = RobotTwin('hand16', tendons, qpos=np.full(8, q))
        arms[q] = np.abs(twin.moment_arms())
    for k, name in enumerate(tendons):
        joint = 0 if '_mcp_' in name else 1           # index finger: columns 0 and 1
        if not name.startswith('index_'):
            continue
        gain = arms[1.0][k, joint] - arms[0.1][k, joint]
        assert gain > (0.0005 if 'flexor' in name else 0.002), (name, arms[0.1][k, joint])
