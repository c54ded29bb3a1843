"""The example robot client, `elbow_demo` (issue 13, item 5): it reaches its angles."""

from __future__ import annotations

import os
import subprocess

import pytest
from conftest import ROOT, executable

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('mujoco')


def test_elbow_demo_reaches_each_angle_and_plots(tmp_path, ros_domain):
    png = tmp_path / 'elbow.png'
    demo = subprocess.run(executable('elbow_demo') + ['--targets', '0.5', '-0.3', '--hold',
                                                      '2.5', '--plot', str(png)],
                          cwd=str(ROOT), env=os.environ.copy(), capture_output=True,
                          text=True, timeout=120)
    out = demo.stdout + demo.stderr
    assert demo.returncode == 0, out
    assert 'every angle reached within 0.05 rad' in out
    rows = [line.split() for line in out.splitlines()
            if line.strip() and line.split()[0] in ('28.6', '-17.2')]
    assert [r[0] for r in rows] == ['28.6', '-17.2'], out
    for r in rows:
        assert abs(float(r[2])) < 3.0, out         # error, degrees
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_the_client_publishes_only_tension_commands(client):
    from tendon_actuator_sim.elbow_demo import ElbowClient
    node = ElbowClient(context=client.context)
    try:
        client.spin_until(
            lambda: client.node.get_publisher_names_and_types_by_node('elbow_demo', '/'),
            10.0, 'the client in the graph')
        topics = {t for t, _ in client.node.get_publisher_names_and_types_by_node(
            'elbow_demo', '/')}
        # /rosout and /parameter_events: every rclpy node has them.
        assert topics - {'/rosout', '/parameter_events'} == {
            '/biceps/tension_command', '/triceps/tension_command'}
    finally:
        node.destroy_node()


def test_the_length_panel_says_it_is_the_length_reeled_in(tmp_path):
    """Issue 25, item 8: tendon_length rises as the elbow flexes; MuJoCo's path falls."""
    import numpy as np
    from tendon_actuator_sim.elbow_demo import plot
    rows = np.zeros((10, 9))
    rows[:, 0] = np.arange(10) * 0.01
    labels = plot(rows, tmp_path / 'p.png')
    assert 'reeled in' in labels[2] and 'tendon_length' in labels[2]
