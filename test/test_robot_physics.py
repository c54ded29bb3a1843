"""The robot twin's physics against hand calculation (issue 13, item 4).

The shipped elbow (tendon_actuator_sim/models/elbow.xml): forearm m = 1.0 kg with its
centre of mass l = 0.15 m from the axis, inertia about the axis I = 0.0075 + m l^2 =
0.03 kg m^2, joint damping b = 0.05 N m s/rad, biceps and triceps wrapped on a pulley of
radius r = 20 mm on the axis. Every number below comes from those, not from the model.
The actuators are the plant (core/plant.py) under the node's own tension controller
(core/controller.py, TUNED gains) fed the true tension, with noiseless sensors.
"""

import dataclasses

import numpy as np
import pytest

mujoco = pytest.importorskip('mujoco')

from tendon_actuator_driver.core.controller import TensionController, TUNED  # noqa: E402
from tendon_actuator_driver.core.observer import LengthObserver  # noqa: E402
from tendon_actuator_driver.core.plant import PlantParams  # noqa: E402
from tendon_actuator_sim.joint_pd import JointPdGains, antagonist_tensions  # noqa: E402
from tendon_actuator_sim.robot import RobotTwin  # noqa: E402
from tendon_actuator_sim.sim_backend import NOISE_FIELDS  # noqa: E402

M, L, I, B, R, G = 1.0, 0.15, 0.0075 + 1.0 * 0.15 ** 2, 0.05, 0.02, 9.81
DT = 1e-3
NOISELESS = dataclasses.replace(PlantParams(), **{f: 0.0 for f in NOISE_FIELDS})
#: Spring and tendon in series: the stiffness between spool and robot (N/m).
K = 1.0 / (1.0 / NOISELESS.spring_stiffness + 1.0 / NOISELESS.tendon_stiffness)
BICEPS, TRICEPS = 0, 1


class Elbow:
    """The elbow twin with both actuators under tension control, stepped at 1 kHz."""

    def __init__(self, gravity=True, q0=0.0, pretension=None):
        # A negative slack is a pre-stretch: both tendons start taut at `pretension`.
        slack = 0.0 if pretension is None else -pretension / K
        self.twin = RobotTwin('elbow', ['biceps', 'triceps'], dt=DT, params=NOISELESS,
                              seed=0, slack=slack, qpos=np.array([q0]))
        if not gravity:
            self.twin.model.opt.gravity[:] = 0.0
            mujoco.mj_forward(self.twin.model, self.twin.data)  # no stale gravity force
        self.control = TensionController(2, TUNED)
        self.observer = LengthObserver(2, NOISELESS.spool_radius,
                                       NOISELESS.radius_growth / (2 * NOISELESS.spool_radius))
        self.enabled = np.ones(2, dtype=bool)
        self.observe()

    @property
    def q(self):
        return float(self.twin.joint_positions[0])

    @property
    def qdot(self):
        return float(self.twin.joint_velocities[0])

    def observe(self):
        self.observer.update(self.twin.plant.sensors().hall_angle, np.ones(2, bool), DT)

    def step(self, setpoint):
        plant = self.twin.plant
        duty = self.control.update(np.asarray(setpoint, dtype=float), plant.tension,
                                   plant.spool_velocity * NOISELESS.spool_radius,
                                   self.enabled, DT)
        self.twin.step(duty)
        self.observe()

    def run(self, setpoint, seconds):
        for _ in range(int(round(seconds / DT))):
            self.step(setpoint(self) if callable(setpoint) else setpoint)


def test_the_model_is_what_the_hand_calculation_assumes():
    """Mass, inertia about the axis and moment arms of the shipped file, from MuJoCo."""
    e = Elbow()
    m = e.twin.model
    forearm = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, 'forearm')
    assert m.body_mass[forearm] == pytest.approx(M)
    mass_matrix = np.zeros((1, 1))
    mujoco.mj_fullM(m, e.twin.data, mass_matrix)
    assert mass_matrix[0, 0] == pytest.approx(I, rel=1e-6)
    for q in np.linspace(-1.1, 1.1, 9):
        e.twin.data.qpos[0] = q
        mujoco.mj_forward(m, e.twin.data)
        np.testing.assert_allclose(e.twin.moment_arms()[:, 0], [R, -R], rtol=1e-6)


def test_equal_tensions_hold_the_elbow_where_it_is_without_gravity():
    e = Elbow(gravity=False, q0=0.4, pretension=60.0)
    e.run([60.0, 60.0], 2.0)
    assert e.q == pytest.approx(0.4, abs=2e-3)
    np.testing.assert_allclose(e.twin.plant.tension, [60.0, 60.0], atol=1.0)


def test_equal_tensions_let_gravity_take_the_forearm_to_its_lower_limit():
    """No net tendon torque: the forearm falls to where the model stops it, -1.2 rad."""
    e = Elbow(gravity=True, q0=0.0, pretension=60.0)
    e.run([60.0, 60.0], 3.0)
    assert e.q == pytest.approx(-1.2, abs=0.02)
    assert abs(e.qdot) < 0.01


def test_a_tension_difference_gives_the_torque_moment_arm_times_difference():
    """I * dw/dt + b * w, measured from the motion, is r * (T_biceps - T_triceps)."""
    e = Elbow(gravity=False, q0=-0.5, pretension=60.0)
    measured, expected = [], []
    for _ in range(150):
        w0 = e.qdot
        e.step([100.0, 60.0])
        w1 = e.qdot
        tension = e.twin.plant.tension     # the tension applied over this step
        measured.append(I * (w1 - w0) / DT + B * w1)
        expected.append(R * (tension[BICEPS] - tension[TRICEPS]))
    # From 50 ms on: the difference has built up to 10-20 N (0.2-0.4 N m).
    measured, expected = np.array(measured[50:]), np.array(expected[50:])
    assert e.q > -0.5 + 0.005          # it moved: flexion
    assert expected.min() > 0.08
    np.testing.assert_allclose(measured, expected, rtol=0.02)


#: A joint PD the tension loops can follow: kp = 20 N m/rad already oscillates.
PD = JointPdGains(kp=10.0, kd=0.5, floor=40.0, pretension=10.0, max_tension=250.0)


@pytest.mark.parametrize('target', [0.0, 0.6, -0.5])
def test_holding_the_forearm_against_gravity_takes_m_g_l_cos_over_r(target):
    """Where the forearm comes to rest, the tension difference is m g l cos(q) / r.

    The PD knows nothing of gravity: the forearm sags to where the PD's torque carries it.
    """
    gains = PD

    def pd(e):
        flexor, extensor = antagonist_tensions(e.q, e.qdot, target, R, gains)
        return [float(flexor), float(extensor)]

    e = Elbow(gravity=True, q0=target, pretension=40.0)
    e.run(pd, 4.0)
    assert abs(e.qdot) < 5e-3
    assert e.q == pytest.approx(target - M * G * L * np.cos(target) / PD.kp, abs=0.05)
    tension = e.twin.plant.tension
    need = M * G * L * np.cos(e.q) / R
    assert tension[BICEPS] - tension[TRICEPS] == pytest.approx(need, rel=0.05)
    assert need > 50.0


def test_a_joint_driven_towards_an_actuator_slackens_its_tendon():
    """Pushed into flexion with both motors unpowered, the biceps goes slack.

    The biceps' path shortens faster than anything reels it in, so its tension is zero and
    its spool stays where it was (the slack is r * angle); the triceps is pulled out and
    its spool follows its path.
    """
    e = Elbow(gravity=False, q0=0.0, pretension=20.0)
    e.enabled[:] = False
    start_length = e.observer.length.copy()
    start_path = e.twin.path_length
    e.twin.data.qfrc_applied[0] = 0.3    # N m, flexing: a hand pushing the forearm up
    e.run([0.0, 0.0], 1.0)
    assert e.q > 0.2
    path_change = e.twin.path_length - start_path
    assert path_change[BICEPS] == pytest.approx(-R * e.q, rel=1e-3)
    assert e.twin.plant.tension[BICEPS] == 0.0
    reeled = e.observer.length - start_length          # positive: reeled in
    # The biceps spool moved at most by what 20 N of pretension paid out (20 N / K).
    assert abs(reeled[BICEPS]) < 20.0 / K + 1e-4
    # The triceps' spool paid out what its path grew by, less the stretch it lost.
    stretch_change = (e.twin.plant.tension[TRICEPS] - 20.0) / K
    assert reeled[TRICEPS] == pytest.approx(-path_change[TRICEPS] + stretch_change, abs=1e-4)


def test_the_observed_length_follows_the_path_while_taut():
    """Moved from -0.5 to 0.7 rad, each observed length follows its tendon's path.

    It changes by minus the path's change plus the change of the stretch (tension /
    stiffness) and creep: within 0.5 mm over 24 mm of travel while moving (the rest is the
    tendon's damping force while the tension changes, and 2 ms of sensor latency), within
    0.05 mm at rest.
    """
    e = Elbow(gravity=True, q0=-0.5, pretension=40.0)

    def hold(e):
        flexor, extensor = antagonist_tensions(e.q, e.qdot, -0.5, R, PD,
                                               M * G * L * np.cos(e.q))
        return [float(flexor), float(extensor)]

    e.run(hold, 1.0)   # settled at -0.5 rad first
    start_length = e.observer.length.copy()
    start_path = e.twin.path_length
    start_tension = e.twin.plant.tension
    worst, at_rest = 0.0, 0.0
    for k in range(3000):
        target = -0.5 + 1.2 * min(k / 1500.0, 1.0)
        gravity = M * G * L * np.cos(e.q)     # feedforward, so that it gets there
        flexor, extensor = antagonist_tensions(e.q, e.qdot, target, R, PD, gravity)
        e.step([float(flexor), float(extensor)])
        plant = e.twin.plant
        assert (plant.tension > 0.0).all()
        stretch = (plant.tension - start_tension) / K + plant.creep
        error = (e.observer.length - start_length) + (e.twin.path_length - start_path) \
            - stretch
        worst = max(worst, float(np.abs(error).max()))
        if k >= 2500:
            at_rest = max(at_rest, float(np.abs(error).max()))
    assert abs(e.q - 0.7) < 0.01
    travel = np.abs(e.twin.path_length - start_path)
    assert (travel > 0.02).all()
    assert worst < 5e-4
    assert at_rest < 5e-5


@pytest.mark.parametrize('spring, chatters', [(NOISELESS.spring_stiffness, False), (1e7, True)])
def test_the_tuned_tension_loop_needs_the_series_spring(spring, chatters):
    """Why the robot keeps the bench's 16 N/mm spring in series with each tendon.

    The gains are tuned against that compliance. A bare tendon (spring 1e7 N/m, 1700 N/mm
    with the tendon) between the spool and the forearm makes the same loop chatter: the
    tendon goes slack and snaps taut at several times the setpoint.
    """
    params = dataclasses.replace(NOISELESS, spring_stiffness=spring)
    twin = RobotTwin('elbow', ['biceps', 'triceps'], params=params, seed=0, slack=0.0)
    control = TensionController(2, TUNED)
    setpoint, tensions = np.array([100.0, 60.0]), []
    for _ in range(3000):
        duty = control.update(setpoint, twin.plant.tension,
                              twin.plant.spool_velocity * NOISELESS.spool_radius,
                              np.ones(2, dtype=bool), DT)
        twin.step(duty)
        tensions.append(twin.plant.tension)
    late = np.array(tensions[500:])
    if chatters:
        assert late.min() == 0.0 and late.max() > 3.0 * setpoint.max()
    else:
        assert (np.abs(late - setpoint) < 0.25 * setpoint).all()


def test_a_model_with_a_shorter_timestep_is_substepped():
    """A 0.25 ms model under a 1 ms control period: four plant and model steps per step.

    The forearm falls from horizontal with both tendons slack: free fall about the axis,
    the same whichever the step, and the plant's clock keeps the control period.
    """
    from tendon_actuator_sim.robot import load_model, model_path
    runs = {}
    for timestep in (1e-3, 2.5e-4):
        model = load_model(model_path('elbow'), ['biceps', 'triceps'])
        model.opt.timestep = timestep
        twin = RobotTwin(model, ['biceps', 'triceps'], dt=DT, params=NOISELESS, seed=0,
                         slack=0.05)
        assert twin.substeps == round(DT / timestep)
        for _ in range(200):
            twin.step(np.zeros(2))
        assert twin.t == pytest.approx(0.2)
        assert (twin.plant.tension == 0.0).all()
        runs[timestep] = twin.joint_positions[0]
    # 0.2 s of fall from horizontal: about -(m g l / I) t^2 / 2 = -0.98 rad, less damping.
    assert -1.0 < runs[1e-3] < -0.8
    assert runs[2.5e-4] == pytest.approx(runs[1e-3], abs=0.01)


def test_the_actuators_may_name_the_tendons_in_any_order():
    """Actuators listed against the model's tendon order: the same robot, permuted.

    The twin reads path lengths and writes tensions as a slice when the tendons are the
    model's consecutive ones in order, by index otherwise; both must move the same robot.
    """
    duty = {'biceps': 0.2, 'triceps': 0.05}   # both taut, the forearm near horizontal
    runs = {}
    for order in (['biceps', 'triceps'], ['triceps', 'biceps']):
        twin = RobotTwin('elbow', order, dt=DT, params=NOISELESS, seed=0, slack=0.001)
        for _ in range(600):
            twin.step(np.array([duty[t] for t in order]))
        tension = dict(zip(order, twin.plant.tension))
        length = dict(zip(order, twin.path_length))
        runs[tuple(order)] = (twin.joint_positions[0], tension, length)
    (q_a, t_a, l_a), (q_b, t_b, l_b) = runs.values()
    assert t_a['biceps'] > 50.0 and t_a['triceps'] > 20.0
    assert q_b == q_a
    assert t_b == t_a and l_b == l_a
