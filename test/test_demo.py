"""README's main job, `demo`: the sim starts, the steps run, tension follows; Ctrl-C ends it."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest
from conftest import ROOT, executable

pytest.importorskip('rclpy')


def start_demo(*args):
    return subprocess.Popen(executable('demo') + list(args), cwd=str(ROOT), env=os.environ.copy(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def test_demo_steps_and_reports_each_step():
    demo = start_demo('--steps', '80', '200', '--hold', '1.5')
    out, _ = demo.communicate(timeout=90)
    assert demo.returncode == 0, out
    assert 'tension followed every setpoint within 2 %' in out
    rows = [line.split() for line in out.splitlines()
            if line.lstrip().startswith(('80 N', '200 N'))]
    assert [r[0] for r in rows] == ['80', '200'], out
    for r in rows:
        rise_ms = float(r[2])
        assert 50.0 < rise_ms < 500.0, out


def test_ctrl_c_ends_the_demo_and_its_sim_quietly():
    demo = start_demo('--hold', '5')
    deadline = time.monotonic() + 60.0
    lines = []
    while not any('setpoint N' in line for line in lines):  # the steps have begun
        assert time.monotonic() < deadline and demo.poll() is None, ''.join(lines)
        lines.append(demo.stdout.readline())
    time.sleep(0.5)
    os.killpg(demo.pid, signal.SIGINT)  # as Ctrl-C in a terminal: the whole group
    out, _ = demo.communicate(timeout=20)
    out = ''.join(lines) + out
    assert demo.returncode == 130, out
    assert 'Traceback' not in out, out
