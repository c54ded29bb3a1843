"""Publishers whose clocks disagree with the node's, through DDS, against the sim node.

A publisher's DDS source timestamp comes from its process's system clock, which rclpy
cannot set; so the skewed publisher runs in a process of its own with `clock_gettime`
shifted by a small LD_PRELOAD library built here (the shift is changed at run time).
One sim node serves every check (issue 21, items 4 and 5; issue 25, item 3b):

* a publisher 10 s ahead has its commands refused, counted and reported with its GID
  (before: applied; a command it sent during a stall was applied on resume);
* the operator's 0 N right after the 120 N of a publisher 45 ms ahead is taken (before:
  dropped as a "copy", the actuator kept 120 N);
* JointState header stamps of now - 1e6 s and now + 1 h are refused, 0 is unstamped
  (before: all taken);
* best-effort and reliable publishers are both taken with no "incompatible QoS" warning
  in the node's log (before: one for every publisher).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time

import pytest
from conftest import commander, LineProcess, StateWatcher

rclpy = pytest.importorskip('rclpy')
from builtin_interfaces.msg import Time  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

SHIM = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdlib.h>
#include <time.h>
static long long shift = 0;
void clock_shift_set(long long ns) { shift = ns; }
int clock_gettime(clockid_t id, struct timespec *ts) {
    static int (*real)(clockid_t, struct timespec *) = 0;
    if (!real) real = (int (*)(clockid_t, struct timespec *))dlsym(RTLD_NEXT, "clock_gettime");
    int r = real(id, ts);
    if (r == 0 && shift && (id == CLOCK_REALTIME || id == CLOCK_REALTIME_COARSE)) {
        long long ns = (long long)ts->tv_sec * 1000000000LL + ts->tv_nsec + shift;
        ts->tv_sec = ns / 1000000000LL;
        ts->tv_nsec = ns % 1000000000LL;
    }
    return r;
}
"""

#: On stdin: `shift NS` (the process's system clock runs NS ahead from now on) and
#: `pub TOPIC VALUE` (a reliable Float64, from a publisher per topic that has matched
#: the node's two subscriptions); each is answered `ok` on stdout, the first line with
#: its GIDs-to-be unknown. The node's side is checked by the test.
PUBLISHER = r"""
import ctypes, sys, time
import rclpy
from std_msgs.msg import Float64
shim = ctypes.CDLL(sys.argv[1])  # the preloaded library itself
rclpy.init()
node = rclpy.create_node('skewed_publisher')
pubs = {}
print('ready', flush=True)
for line in sys.stdin:
    command, *args = line.split()
    if command == 'shift':
        shim.clock_shift_set(ctypes.c_longlong(int(args[0])))
    elif command == 'pub':
        topic, value = args
        if topic not in pubs:
            pubs[topic] = node.create_publisher(Float64, topic, 10)
        deadline = time.monotonic() + 30.0
        while pubs[topic].get_subscription_count() < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        if pubs[topic].get_subscription_count() < 2:
            print('the node did not match in 30 s', flush=True)
            continue
        pubs[topic].publish(Float64(data=float(value)))
    print('ok', flush=True)
"""


@pytest.fixture(scope='module')
def shim(tmp_path_factory):
    """The clock-shifting library, built here (skipped without a C compiler)."""
    cc = shutil.which('cc') or shutil.which('gcc')
    if cc is None:
        pytest.skip('no C compiler to build the clock shim')
    folder = tmp_path_factory.mktemp('clock_shim')
    (folder / 'shift.c').write_text(SHIM)
    lib = folder / 'shift.so'
    subprocess.run([cc, '-shared', '-fPIC', '-O2', '-o', str(lib), str(folder / 'shift.c'),
                    '-ldl'], check=True)
    return lib


@pytest.fixture
def skewed(shim, ros_domain):
    """The PUBLISHER process: `send(line)` returns once it answered."""
    proc = LineProcess([sys.executable, '-c', PUBLISHER, str(shim)], 'ok',
                       env=dict(os.environ, LD_PRELOAD=str(shim)))
    yield proc.send
    proc.close()


def commands_status(w):
    st = w.diagnostics['commands'][-1]
    return st, {kv.key: kv.value for kv in st.values}


def test_publishers_clocks_and_qos(node_process, client, skewed):
    proc = node_process('sim', params={
        'actuators': ['a', 'b'], 'sim.seed': 3, 'diagnostics_rate': 10.0,
        'a.state_rate': 100.0, 'b.state_rate': 500.0})
    w = StateWatcher(client, ['a', 'b'])
    w.wait_measured()
    cmd_a, cmd_b = commander(client, 'a', w), commander(client, 'b', w)
    cmd_a(50.0)
    cmd_b(10.0)

    # Item 4: a publisher 10 s ahead. Each of its commands is refused, and counted.
    skewed(f'shift {10 * 10**9}')
    count = len(w.states['a'])
    for _ in range(5):
        skewed('pub /a/tension_command 120.0')
        client.spin_for(0.05)
    w.wait_diag('a', lambda st, v: int(v['commands refused, publisher clock ahead']) >= 1,
                5.0, 'a refusal for the clock ahead')
    client.spin_for(0.3)
    assert all(m.tension_command == 50.0 for m in w.states['a'][count:])
    assert "publisher's clock ahead" in w.diag('a')[1]['last refusal']
    client.spin_until(lambda: 'ahead' in commands_status(w)[0].message, 5.0,
                      'the commands status naming the publisher')
    message = commands_status(w)[0].message
    found = re.search(r'/a/tension_command: publisher ([0-9a-f]{32}) clock (\S+) s ahead',
                      message)
    # The offset seen is the stamp less its receipt: 10 s less the delivery, which took
    # 0.2 s once at a load of 7 (9.804 s seen).
    assert found and 9.0 < float(found[2]) < 10.1, message
    log = proc.output()  # the log line names the same publisher
    assert "refused: publisher's clock ahead" in log and found[1] in log

    # Item 5: the operator's 0 N right after a publisher 45 ms ahead sent 120 N.
    skewed(f'shift {45 * 10**6}')
    op = client.node.create_publisher(Float64, '/b/tension_command', 10)
    client.spin_until(lambda: op.get_subscription_count() >= 2, 10.0, 'both subscriptions')
    for value, send in ((20.0, lambda: skewed('pub /b/tension_command 20.0')),
                        (15.0, lambda: op.publish(Float64(data=15.0)))):
        send()  # both publishers matched both ways first (and within the limit: taken)
        client.spin_until(lambda: w.last('b').tension_command == value, 5.0, f'{value} N')
    # The 120 N is taken first (so DDS's order between two processes is not left to
    # chance), then the 0 N is sent at once: well within the 45 ms by which the 120 N's
    # source timestamp is later, as with the operator's stop in the report.
    skewed('pub /b/tension_command 120.0')
    client.spin_until(lambda: w.last('b').tension_command == 120.0, 5.0, '120 N taken')
    op.publish(Float64(data=0.0))
    client.spin_until(lambda: w.last('b').tension_command == 0.0, 5.0,
                      "the operator's 0 N taken")
    assert commands_status(w)[1]['/b/tension_command: commands dropped'] == '0'

    # Item 4: JointState header stamps are checked; 0 is unstamped.
    pub = client.node.create_publisher(JointState, '/robot_joint_commands', 10)
    client.spin_until(lambda: pub.get_subscription_count() >= 2, 10.0, 'both subscriptions')
    refused = int(w.diag('a')[1]['setpoints refused'])

    def joint(value, stamp_s):
        stamp = Time(sec=int(stamp_s), nanosec=int((stamp_s % 1) * 1e9))
        msg = JointState(name=['a'], effort=[value])
        msg.header.stamp = stamp
        pub.publish(msg)
    count = len(w.states['a'])
    joint(61.0, time.time() - 1e6)  # one at a time: the node keeps the newest only
    w.wait_diag('a', lambda st, v: int(v['setpoints refused']) > refused, 5.0, 'stale stamp')
    assert 'stale command' in w.diag('a')[1]['last refusal']
    joint(62.0, time.time() + 3600.0)
    w.wait_diag('a', lambda st, v: 'header stamp' in v['last refusal'], 5.0, 'stamp ahead')
    assert not {61.0, 62.0} & {m.tension_command for m in w.states['a'][count:]}
    joint(63.0, 0.0)
    client.spin_until(lambda: w.last('a').tension_command == 63.0, 5.0, 'unstamped taken')
    joint(64.0, time.time())
    client.spin_until(lambda: w.last('a').tension_command == 64.0, 5.0, 'stamped now taken')

    # Issue 25, 3b: a best-effort publisher too; no false warning for either kind.
    be = client.node.create_publisher(Float64, '/a/tension_command', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))

    def be_taken():
        be.publish(Float64(data=70.0))
        return w.last('a').tension_command == 70.0
    client.spin_until(be_taken, 5.0, 'a best-effort command taken')
    client.spin_for(0.5)
    assert 'incompatible QoS' not in proc.output()
