"""The experiment and analyze executables end to end, against the sim over real DDS.

One recorded run is shared by the module: the sim in its own process, the experiment
executable stepping it (100 N, 200 N) with --record, a test client listening to what the
sim publishes. Then analyze turns the bag into the report, and an independent reader
(`rosbags`, with the ActuatorState definition registered from the .msg file) checks that
the bag holds what was published and that analyze read exactly what is in it.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
import shutil
import struct
import subprocess
import sys
import time

from bag_order import assert_bags_in_log_time_order
from conftest import Client, NodeProcess, ROOT
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from tendon_actuator_driver.lab import analyze, experiment  # noqa: E402
from tendon_actuator_driver.lab import report, tables  # noqa: E402
from tendon_actuator_msgs.msg import ActuatorState  # noqa: E402

# rosbags' parser (lark) imports modules Python 3.11 deprecates; not ours to fix.
pytestmark = pytest.mark.filterwarnings('ignore:module .sre_:DeprecationWarning')

STATE_MSG = ROOT / 'tendon_actuator_msgs' / 'msg' / 'ActuatorState.msg'
SETPOINTS = (100.0, 200.0)
HOLD, REST = 1.5, 1.0


def tool(name: str):
    """Command line of an installed executable of the package, else its module."""
    try:
        from ament_index_python.packages import get_package_prefix
        exe = Path(get_package_prefix('tendon_actuator')) / 'lib' / 'tendon_actuator' / name
        if exe.exists():
            return [str(exe)]
    except (ImportError, LookupError):
        pass
    return [sys.executable, '-m', f'tendon_actuator_driver.{name}']


def run(cmd, timeout: float, env=None) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=str(ROOT), env=env or os.environ.copy(), timeout=timeout,
                          capture_output=True, text=True)


def png_size(path: Path):
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and data[12:16] == b'IHDR', f'{path}: not a PNG'
    return struct.unpack('>II', data[16:24])


# ------------------------------------------------------------------------ pure parts


def test_step_schedule_is_the_papers_protocol():
    phases = experiment.step_schedule(experiment.PAPER_SETPOINTS, experiment.PAPER_HOLD,
                                      experiment.PAPER_REST)
    assert [(p.setpoint, p.duration) for p in phases[:3]] == [(0.0, 2.0), (50.0, 3.0),
                                                              (0.0, 2.0)]
    assert len(phases) == 13 and phases[-1].setpoint == 0.0
    assert experiment.schedule_duration(phases, 0.0) == pytest.approx(32.0)
    stair = experiment.step_schedule([100.0, 200.0], 1.0, 0.0)
    assert [p.setpoint for p in stair] == [0.0, 100.0, 200.0, 0.0]
    assert experiment.schedule_duration(stair, 100.0) == pytest.approx(4 * 1.0 + (1 + 1 + 2))
    assert experiment.ramp_value(100.0, 200.0, 50.0, 1.0) == 150.0
    assert experiment.ramp_value(100.0, 0.0, 50.0, 1.0) == 50.0
    assert experiment.ramp_value(100.0, 0.0, 50.0, 3.0) == 0.0
    assert experiment.ramp_value(100.0, 0.0, 0.0, 0.0) == 0.0


def test_experiment_without_actuator_says_so():
    started = time.monotonic()
    done = run(tool('experiment') + ['--actuators', 'ghost', '--wait', '1'], timeout=30)
    assert done.returncode == 1, done.stdout + done.stderr
    assert 'no actuator publishing /ghost/state' in done.stderr
    assert time.monotonic() - started < 20


def test_paper_protocol_refuses_its_fixed_options():
    done = run(tool('experiment') + ['--protocol', 'paper', '--hold', '1'], timeout=30)
    assert done.returncode == 2 and '--protocol paper fixes --hold' in done.stderr


# ------------------------------------------------------------------------ a recorded run


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """Sim + experiment --record, with a client keeping every state the sim published."""
    # A domain outside the 1..100 the per-test fixture hands out: nothing else sees it.
    env = dict(os.environ, ROS_DOMAIN_ID=str(101 + os.getpid() % 100))
    out = tmp_path_factory.mktemp('experiment')
    bag = out / 'bag'
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv('ROS_DOMAIN_ID', env['ROS_DOMAIN_ID'])
        sim = NodeProcess('sim', params={'actuators': ['a'], 'sim.real_time_factor': 1.0,
                                         'a.state_rate': 200.0, 'sim.seed': 3})
        client = Client('published_states')
    published = []
    try:
        client.node.create_subscription(ActuatorState, '/a/state', published.append, 1000)
        # Start only once this client hears the sim: under load discovery takes seconds,
        # and what the recorder got before then this client would never have seen.
        client.spin_until(lambda: bool(published), 30.0, 'the first state')
        proc = subprocess.Popen(
            tool('experiment') + ['--actuators', 'a', '--setpoints', *map(str, SETPOINTS),
                                  '--hold', str(HOLD), '--rest', str(REST),
                                  '--record', str(bag)],
            cwd=str(ROOT), env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 60.0
        while proc.poll() is None:
            if time.monotonic() > deadline:
                proc.kill()
                pytest.fail('the experiment did not finish within 60 s:\n'
                            + proc.communicate()[0])
            client.executor.spin_once(timeout_sec=0.02)
        client.spin_for(0.2)
        output = proc.communicate()[0]
        yield {'bag': bag, 'out': out, 'code': proc.returncode, 'output': output,
               'published': published, 'sim': sim}
    finally:
        client.close()
        sim.stop()


@pytest.fixture(scope='module')
def analyzed(recorded):
    """Run analyze on the bag; its report directory and output."""
    out = recorded['out'] / 'report'
    done = run(tool('analyze') + [str(recorded['bag']), '--out', str(out)], timeout=60)
    return {'out': out, 'done': done}


def test_experiment_runs_the_protocol_and_closes_the_bag(recorded):
    output = recorded['output']
    assert recorded['code'] == 0, output + recorded['sim'].output()
    assert 'step 1/2' in output and 'step 2/2' in output          # progress lines
    assert 'setpoint  200.0 N' in output
    assert f'bag closed: {recorded["bag"]}' in output
    bag = recorded['bag']
    assert (bag / 'metadata.yaml').exists()
    from tendon_actuator_driver.lab.bag import is_complete_mcap
    assert [is_complete_mcap(f) for f in bag.glob('*.mcap')] == [True]
    assert assert_bags_in_log_time_order(bag) > 1000  # the file streams in time order


def test_analyze_reports_each_step(recorded, analyzed):
    done, out = analyzed['done'], analyzed['out']
    assert done.returncode == 0, done.stdout + done.stderr
    assert 'Steps' in done.stdout and 'rise' in done.stdout and '(ms)' in done.stdout
    rows = list(csv.DictReader((out / 'report.csv').open()))
    assert [float(r['setpoint_N']) for r in rows] == list(SETPOINTS), rows
    for r in rows:
        assert r['actuator'] == 'a'
        # Every step, the first too: a rest at 0 N no longer winds the integral up against
        # a slack tendon (the node relaxes at a zero setpoint).
        assert float(r['steady_state_error_pct']) < 2.0, r
        assert 30.0 < float(r['rise_time_ms']) < 1000.0, r
        assert float(r['overshoot_pct']) < 30.0, r
        # The steady window: the last 0.5 s before the release, which comes HOLD after the
        # step, or later by the command's and the state's latency (a stalled host): never
        # earlier, as below for the step times.
        start, end = float(r['steady_window_start_s']), float(r['steady_window_end_s'])
        assert end - start == pytest.approx(0.5, abs=0.011), r
        assert HOLD - 0.05 <= end <= HOLD + 0.5, r
    # Phases count from when the state shows the new setpoint: never shorter, later by
    # the command's and the state's latency at most.
    step_times = [float(r['step_time_s']) for r in rows]
    assert HOLD + REST - 0.011 <= step_times[1] - step_times[0] <= HOLD + REST + 0.5
    md = (out / 'report.md').read_text()
    assert '| a | 1 | 100.0 |' in md and '## Per actuator' in md
    for name in ('tension.png', 'steps.png', 'length.png'):
        width, height = png_size(out / name)
        assert width > 400 and height > 200
        assert f'({name})' in md


def test_the_bag_holds_what_was_published(recorded):
    """rosbags, an independent reader, finds every published state in the bag, unchanged."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_types_from_msg, get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(STATE_MSG.read_text(), analyze.STATE_TYPE))
    with Reader(recorded['bag']) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        states = [store.deserialize_cdr(raw, c.msgtype)
                  for c, _, raw in reader.messages() if c.topic == '/a/state']
        commands = [store.deserialize_cdr(raw, c.msgtype).data
                    for c, _, raw in reader.messages() if c.topic == '/a/tension_command']
    assert counts['/a/state'] == len(states) > 0 and counts['/a/tension_command'] > 0
    assert '/diagnostics' in counts
    assert set(commands) <= {0.0, *SETPOINTS} and set(SETPOINTS) <= set(commands)

    def key(m):
        return m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec

    sent = {key(m): m for m in recorded['published']}
    bagged = [key(m) for m in states]
    assert bagged == sorted(bagged)
    missing_from_client = [k for k in bagged if k not in sent]
    assert len(missing_from_client) <= len(bagged) // 100
    for m in states:
        p = sent.get(key(m))
        if p is None:
            continue
        for name in ('tension', 'tension_setpoint', 'tendon_length', 'duty', 'mode',
                     'measured', 'name'):
            assert getattr(m, name) == getattr(p, name), (name, key(m))
    # Everything published while the recorder ran is in the bag (allowing 1 % at most).
    window = [k for k in sent if bagged[0] <= k <= bagged[-1]]
    lost = set(window) - set(bagged)
    assert len(lost) <= len(window) // 100, f'{len(lost)} of {len(window)} not recorded'


def _rosbags_read(bag: Path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_types_from_msg, get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(STATE_MSG.read_text(), analyze.STATE_TYPE))
    rows, commands = [], []
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for c, t, raw in reader.messages():
            if c.topic == '/a/state':
                rows.append((t, store.deserialize_cdr(raw, c.msgtype)))
            elif c.topic == '/a/tension_command':
                commands.append((t, store.deserialize_cdr(raw, c.msgtype).data))
    return counts, rows, commands, store


def test_analyze_reads_what_an_independent_reader_reads(recorded, analyzed):
    counts, rows, commands, _ = _rosbags_read(recorded['bag'])
    ours = analyze.read_bag(recorded['bag'])
    assert ours.message_counts == counts
    s = ours.series['a']
    np.testing.assert_array_equal(s.log_ns, [t for t, _ in rows])
    np.testing.assert_array_equal(
        s.stamp_ns, [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for _, m in rows])
    for field, attr in (('tension', 'tension'), ('setpoint', 'tension_setpoint'),
                        ('length', 'tendon_length'), ('duty', 'duty'), ('mode', 'mode'),
                        ('measured', 'measured')):
        np.testing.assert_array_equal(getattr(s, field), [getattr(m, attr) for _, m in rows],
                                      err_msg=field)
    np.testing.assert_array_equal(s.command_log_ns, [t for t, _ in commands])
    np.testing.assert_array_equal(s.command, [v for _, v in commands])
    # The table from the independent reader's arrays is the one analyze wrote.
    theirs = report.ActuatorSeries(
        'a', [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for _, m in rows],
        [m.tension for _, m in rows], [m.tension_setpoint for _, m in rows],
        [m.tendon_length for _, m in rows], [m.duty for _, m in rows],
        [m.mode for _, m in rows], [m.measured for _, m in rows])
    t0 = int(theirs.stamp_ns[theirs.measured].min())
    expected = tables.steps_csv([('bag', report.analyze_steps(theirs, t0).steps)])
    assert (analyzed['out'] / 'report.csv').read_text() == expected


def test_a_bag_from_another_writer_and_a_comparison(recorded, tmp_path):
    """Read a bag from another writer and a bare .mcap file; compare two bags.

    The other writer is rosbags' MCAP writer, standing in for `ros2 bag record -s mcap`.
    """
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    _, _, _, store = _rosbags_read(recorded['bag'])
    foreign = tmp_path / 'foreign'
    with Reader(recorded['bag']) as reader, \
            Writer(foreign, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store)
                 for c in reader.connections}
        for c, t, raw in reader.messages():
            writer.write(conns[c.id], t, raw)
    assert assert_bags_in_log_time_order(foreign) > 1000
    ours = analyze.read_bag(recorded['bag']).series['a']
    for source in (foreign, next(recorded['bag'].glob('*.mcap'))):
        theirs = analyze.read_bag(source).series['a']
        for field in ('stamp_ns', 'log_ns', 'tension', 'setpoint', 'length', 'command'):
            np.testing.assert_array_equal(getattr(theirs, field), getattr(ours, field))

    out = tmp_path / 'cmp'
    done = run(tool('analyze') + [str(recorded['bag']), str(foreign), '--labels', 'ours',
                                  'rosbags', '--out', str(out), '--format', 'both'],
               timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    # Within 100 columns, but for lines that name a (long, unbreakable) temporary path.
    assert max(len(line) for line in done.stdout.splitlines()
               if '/tmp' not in line) <= 100, done.stdout
    md = (out / 'report.md').read_text()
    assert '| rise (ms) ours | rise (ms) rosbags | rise (ms) paper PID / FF-PID |' in md
    rows = list(csv.DictReader((out / 'report.csv').open()))
    assert [r['run'] for r in rows] == ['ours', 'ours', 'rosbags', 'rosbags']
    drop = {'run'}
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows[:2]] == \
        [{k: v for k, v in r.items() if k not in drop} for r in rows[2:]]
    assert '# Step responses: ours against rosbags' in (out / 'report.md').read_text()
    for name in ('tension.png', 'steps.png', 'length.png'):
        png_size(out / name)
    shutil.rmtree(out)
