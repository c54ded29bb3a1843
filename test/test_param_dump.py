"""What `ros2 param dump` asks, a calibration at 0 N and the top of every range, on both nodes.

One sim and one driver with emulated boards, each started once for the module (issue 25.1,
21.6, 21.7, 25.3):
- `ros2 param dump` and rqt list the parameters, then get all of them in one request; one
  declared parameter without a value (`can.buses`) made that request answer nothing.
- `calibrate_feedforward` with `<a>.max_tension: 0.0` (inside its range) raised in the
  service and ended the node on every backend.
- The top of `kff` and `spool_radius` (0.1, 0.05) failed the board's float32 encoding,
  at start-up and from `ros2 param set`, and ended the driver.
"""

from __future__ import annotations

import os

import pytest
from conftest import Client, NodeProcess, get_params, set_params

rclpy = pytest.importorskip('rclpy')
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rcl_interfaces.srv import GetParameters, ListParameters  # noqa: E402
from tendon_actuator_msgs.srv import CalibrateFeedforward  # noqa: E402

NODES = {'sim': '/sim_node', 'driver': '/driver_node'}
COMMON = {'actuators': ['a', 'b'], 'enable_on_activate': False, 'length_store': 'off',
          'b.max_tension': 0.0}
PARAMS = {'sim': dict(COMMON, **{'sim.seed': 1}),
          'driver': dict(COMMON, **{'can.emulate': True, 'a.kff': 0.1,
                                    'a.spool_radius': 0.05})}


@pytest.fixture(scope='module')
def nodes():
    """The two nodes and a client, in a ROS domain of their own."""
    # A domain outside the 1..100 the per-test fixture hands out: nothing else sees it.
    domain = str(101 + os.getpid() % 100)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv('ROS_DOMAIN_ID', domain)
        procs = {exe: NodeProcess(exe, params=PARAMS[exe],
                                  args=['--ros-args', '-r', f'__node:={NODES[exe][1:]}'])
                 for exe in NODES}
        # A driver for boards on a bus (none there): left unconfigured, its defaults read.
        procs['hardware'] = NodeProcess(
            'driver', params={'actuators': ['a'], 'autostart': False, 'length_store': 'off',
                              'can.interface': 'virtual', 'can.channel': f'none_{domain}'},
            args=['--ros-args', '-r', '__node:=hardware_node'])
        client = Client('param_dump')
    try:
        for exe, node in dict(NODES, hardware='/hardware_node').items():
            client.spin_until(lambda: procs[exe].proc.poll() is not None or node[1:] in
                              client.node.get_node_names(), 30.0, f'{exe} up')
        yield client, procs
    finally:
        client.close()
        for exe, p in procs.items():
            code = p.stop()
            print(f'--- {exe} exited {code}:\n{p.output()}')


def alive(client, procs, exe):
    """The node answers a parameter request and its process runs."""
    assert procs[exe].proc.poll() is None, procs[exe].output()
    assert get_params(client, NODES[exe], ['control_rate']) == [1000.0]


@pytest.mark.parametrize('exe', list(NODES))
def test_every_listed_parameter_is_read_in_one_request(nodes, exe):
    """`ros2 param dump`: ListParameters, then GetParameters of every name at once."""
    client, procs = nodes
    listed = client.call(ListParameters, f'{NODES[exe]}/list_parameters',
                         ListParameters.Request()).result.names
    assert 'a.kp' in listed and len(listed) > 40, listed
    if exe == 'driver':
        assert 'can.buses' in listed
    values = client.call(GetParameters, f'{NODES[exe]}/get_parameters',
                         GetParameters.Request(names=listed)).values
    assert len(values) == len(listed), (len(values), len(listed))
    unset = [n for n, v in zip(listed, values) if v.type == ParameterType.PARAMETER_NOT_SET]
    assert unset == [], unset
    if exe == 'driver':
        assert get_params(client, NODES[exe], ['can.buses']) == [[]]


@pytest.mark.parametrize('exe', list(NODES))
def test_a_calibration_at_max_tension_0_is_refused_and_the_node_lives(nodes, exe):
    client, procs = nodes
    r = client.call(CalibrateFeedforward, '/b/calibrate_feedforward',
                    CalibrateFeedforward.Request())
    assert not r.success and 'max_tension' in r.message, r.message
    alive(client, procs, exe)


def test_the_top_of_every_board_range_is_taken_at_start_and_at_run_time(nodes):
    client, procs = nodes
    out = procs['driver'].output()
    assert 'refused' not in out and 'Traceback' not in out, out
    results = set_params(client, NODES['driver'], {'b.kff': 0.1, 'b.spool_radius': 0.05})
    assert [r.successful for r in results] == [True, True], results
    alive(client, procs, 'driver')
    assert get_params(client, NODES['driver'], ['a.kff', 'b.spool_radius']) == [0.1, 0.05]
    out = procs['driver'].output()
    assert 'refused' not in out and 'Traceback' not in out, out


def test_the_sim_says_which_model_it_loaded(nodes):
    assert "sim.model '': the bench" in nodes[1]['sim'].output()


def test_a_driver_on_hardware_does_not_enable_on_activate(nodes):
    """After a restart nothing drives a real board before an explicit enable (21.15)."""
    from tendon_actuator_driver.main import CanBackendFactory
    from tendon_actuator_sim.sim_backend import SimBackendFactory
    client, procs = nodes
    assert get_params(client, '/hardware_node', ['enable_on_activate']) == [False]
    # The sim and emulated boards (no motor moves) keep enabling, for the demos.
    assert CanBackendFactory.enables_on_activate({'can.emulate': True})
    assert not hasattr(SimBackendFactory, 'enables_on_activate')  # the node's default: on
