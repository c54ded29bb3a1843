"""The sim node over the robot twin: its own process, the elbow, real DDS (issue 13)."""

from __future__ import annotations

import time

import pytest
from conftest import ROOT, StateWatcher, commander, stamp

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('mujoco')
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from tendon_actuator_msgs.msg import ActuatorState  # noqa: E402

ELBOW = ROOT / 'config' / 'elbow.yaml'


def test_tensions_move_the_elbow_and_joint_states_show_it(node_process, client):
    node_process('sim', params_file=ELBOW, params={'sim.publish_clock': True})
    joints, clocks = [], []
    client.node.create_subscription(JointState, '/joint_states', joints.append, 100)
    client.node.create_subscription(Clock, '/clock', clocks.append, 100)
    w = StateWatcher(client, ['biceps', 'triceps'])
    w.wait_measured()
    client.spin_until(lambda: len(joints) > 5 and clocks, 20.0, 'joint states and clock')
    assert list(joints[-1].name) == ['elbow']
    assert len(joints[-1].position) == 1 and len(joints[-1].velocity) == 1
    assert len(joints[-1].effort) == 1
    # Stamped in simulated time, the time /clock gives.
    last_clock = clocks[-1].clock.sec + clocks[-1].clock.nanosec * 1e-9
    assert abs(stamp(joints[-1]) - last_clock) < 0.5
    # Both tendons slack (drawn slack): gravity takes the forearm to its lower limit.
    client.spin_until(lambda: joints[-1].position[0] < -1.1, 20.0, 'forearm down')

    biceps, triceps = commander(client, 'biceps', w), commander(client, 'triceps', w)
    for name in ('biceps', 'triceps'):
        from std_srvs.srv import SetBool
        client.call(SetBool, f'/{name}/enable', SetBool.Request(data=True))
    triceps(20.0)
    biceps(20.0)
    # 20 N each: no net tendon torque, gravity holds the forearm on its lower limit.
    client.spin_until(lambda: w.settled('triceps', 20.0, 2.0, 0.5)
                      and w.settled('biceps', 20.0, 2.0, 0.5), 30.0,
                      'both at 20 N')
    q0, length0 = joints[-1].position[0], w.last('triceps').tendon_length
    biceps(150.0)
    # 150 N - 20 N at 20 mm is 2.6 N m against 1.47 N m of gravity at most: it rises to
    # its upper limit.
    deadline = time.monotonic() + 30.0
    while not (joints[-1].position[0] > 1.1 and abs(joints[-1].velocity[0]) < 0.01
               and w.settled('triceps', 20.0, 2.0, 0.5)):
        assert time.monotonic() < deadline, f'elbow at {joints[-1].position[0]:.3f} rad'
        client.spin_for(0.1)
        biceps(150.0, taken=False)
        triceps(20.0, taken=False)
    state = w.last('biceps')
    assert state.mode == ActuatorState.MODE_TENSION and state.faults == 0
    assert state.tension > 100.0
    # Issue 25, item 4: the triceps' observed length (the node's observer, with the
    # spool settings config/elbow.yaml gives it) follows its tendon's path. At the same
    # 20 N before and after, the stretch is the same, so the length reeled in changes by
    # minus the path's change: -20 mm/rad on the 20 mm pulley (-18.7 with ks_slope 0).
    q1, length1 = joints[-1].position[0], w.last('triceps').tendon_length
    # Item 7: effort is the tendons' torque on the joint, r (T_biceps - T_triceps).
    torque = 0.020 * (w.last('biceps').tension - w.last('triceps').tension)
    assert joints[-1].effort[0] == pytest.approx(torque, rel=0.05)
    assert q1 - q0 > 2.2
    assert (length1 - length0) / (q1 - q0) == pytest.approx(-0.020, rel=0.01)


def test_a_tendon_the_model_lacks_fails_configure_with_its_name(node_process, client):
    proc = node_process('sim', params_file=ELBOW, params={'triceps.sim.tendon': 'bogus'})
    deadline = time.monotonic() + 20.0
    while 'bogus' not in proc.output():
        assert time.monotonic() < deadline, proc.output()
        time.sleep(0.2)
    time.sleep(0.5)
    out = proc.output()
    assert "has no tendon 'bogus'" in out and 'biceps, triceps' in out


def test_the_same_robot_yaml_runs_the_driver_on_emulated_boards(node_process, client):
    """The driver ignores sim.*: elbow.yaml drives emulated boards (bench plants)."""
    joints = []
    client.node.create_subscription(JointState, '/joint_states', joints.append, 10)
    proc = node_process('driver', params_file=ELBOW, params={'can.emulate': True})
    w = StateWatcher(client, ['biceps', 'triceps'])
    w.wait_measured(30.0)
    send = commander(client, 'biceps', w)
    send(80.0)
    client.spin_until(lambda: w.settled('biceps', 80.0, 4.0, 0.3), 20.0,
                      'biceps within 5 % of 80 N')
    assert w.last('biceps').faults == 0
    assert 'sim.' not in proc.output()           # no complaint about the sim's keys
    assert joints == []                          # no robot model behind the driver
