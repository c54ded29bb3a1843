#!/usr/bin/env python3
"""Board mode against host mode: a frozen driver, setpoint latency, bus load.

(a) Freeze. The emulated boards run in a process of their own, the driver's control loop
    (`CanBackend` + `ControlLoop`, no ROS) in another, linked by python-can's
    `udp_multicast` interface inside a private network namespace that has only loopback
    (ENVIRONMENT.md; needs root and `msgpack`). Each mode holds 150 N; the driver
    process is then frozen for 200 ms (SIGSTOP, SIGCONT), and later frozen again while a
    step to 200 N is handed to it (on its stdin) 50 ms into the freeze. Reported: the
    largest deviation of the true tension from 150 N in the second after the freeze, in %
    of the setpoint (goal in board mode: under 2 %), faults latched, and when the step
    reached the board after it was handed over. The board watchdog is the default 0.1 s;
    the driver's status timeout is 0.5 s, as when emulating: the boards are a process on
    this shared host, which stalls processes for 100 ms now and then.
(b) Latency. `bench_driver.latency` with the driver node in its own process and the
    setpoints published from this one, in board mode: publish to the setpoint frame on
    the bus (p50, p99) and to the board taking it into its loop (goal: p50 <= 1 ms on an
    idle machine; this one is shared, so read it with the load average printed).
(c) Bus. Worst-case load (protocol.bus_budget) and the frames per second counted on the
    bus in 2 s of holding 50 N, for 4 and 8 board-mode actuators at 500 Hz and 1 kHz
    state (goal: 8 at 500 Hz within 70 %); a configuration above 100 % is refused.

    sudo tools/setup.sh python tools/bench_board.py [--skip-freeze] [--skip-latency]
        [--latency-steps 200]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tools'))
GROUP = '239.74.163.2'
HOLD, STEP = 150.0, 200.0
FREEZE = 0.2


def _bus_kwargs() -> dict:
    return {'interface': 'udp_multicast', 'channel': GROUP}


# ------------------------------------------------------------------ (a) children

def board_child(log_path: str) -> int:
    """The boards: emulator on udp_multicast, true tension sampled every 2 ms."""
    from tendon_actuator_driver.canbus.emulator import ActuatorBoardEmulator
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    rows = []
    with ActuatorBoardEmulator([1], GROUP, interface='udp_multicast', seed=5,
                               slack=[0.0]) as emu:
        print('ready', flush=True)
        while not stop.is_set():
            b = emu.board(1)
            rows.append((time.time(), float(emu.plant.tension[0]), b.target, b.setpoint,
                         b.enabled, b.watchdog))
            time.sleep(0.002)
    Path(log_path).write_text(json.dumps(rows))
    return 0


def driver_child(location: str) -> int:
    """The driver's loop over udp_multicast; takes 'cmd <N>' lines on stdin."""
    from dataclasses import replace
    from tendon_actuator_driver.canbus.can_backend import CanBackend
    from tendon_actuator_driver.runtime.control_loop import ControlLoop
    from tendon_actuator_driver.runtime.params import default_settings
    be = CanBackend(['a'], [1], locations=[location], state_rates=[500.0],
                    interface='udp_multicast', channel=GROUP, bitrate=None,
                    status_timeout=0.5, settings={'watchdog_timeout': 0.1})
    with be:
        loop = ControlLoop(be, [replace(default_settings(), control_location=location,
                                        load_cell_offset=0.5)])
        loop.start()
        deadline = time.monotonic() + 10
        while not be.board_configured(0) and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)
        print('enable', loop.enable(0, True), loop.command(0, HOLD), flush=True)
        for line in sys.stdin:
            if line.startswith('cmd '):
                loop.command(0, float(line.split()[1]))
            elif line.startswith('quit'):
                break
        print('faults', int(loop.faults[0]), 'stalls', loop.counters.host_stalls, flush=True)
        loop.stop()
    return 0


def freeze(location: str, ns: str) -> dict:
    tmp = Path(f'/tmp/bench_board_{os.getpid()}_{location}.json')
    exe = ['ip', 'netns', 'exec', ns, sys.executable, __file__]
    boards = subprocess.Popen(exe + ['--board-child', str(tmp)], stdout=subprocess.PIPE,
                              text=True, cwd=str(ROOT))
    assert boards.stdout.readline().strip() == 'ready'
    drv = subprocess.Popen(exe + ['--driver-child', location], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True, cwd=str(ROOT))
    enabled = drv.stdout.readline()
    time.sleep(3.0)  # settle at 150 N
    t_freeze = time.time()
    os.kill(drv.pid, signal.SIGSTOP)
    time.sleep(FREEZE)
    os.kill(drv.pid, signal.SIGCONT)
    time.sleep(1.5)
    t_step_freeze = time.time()
    os.kill(drv.pid, signal.SIGSTOP)
    time.sleep(0.05)
    t_handed = time.time()
    drv.stdin.write(f'cmd {STEP}\n')
    drv.stdin.flush()
    time.sleep(FREEZE - 0.05)
    os.kill(drv.pid, signal.SIGCONT)
    time.sleep(1.5)
    drv.stdin.write('quit\n')
    drv.stdin.flush()
    tail = drv.stdout.read()
    drv.wait(10)
    boards.send_signal(signal.SIGTERM)
    boards.wait(10)
    rows = np.array(json.loads(tmp.read_text()), dtype=float)
    t, tension, target = rows[:, 0], rows[:, 1], rows[:, 2]
    before = (t > t_freeze - 1.0) & (t < t_freeze)
    after = (t >= t_freeze) & (t < t_freeze + 1.0)
    base = float(np.mean(tension[before]))
    dev = float(np.max(np.abs(tension[after] - base)))
    reached = t[(t > t_handed) & (target >= STEP - 0.05)] if location == 'board' else \
        t[(t > t_handed) & (tension >= HOLD + 0.5 * (STEP - HOLD))]
    return {'location': location, 'enabled': enabled.strip(), 'hold': base,
            'max_dev_N': dev, 'max_dev_pct': 100.0 * dev / HOLD,
            'noise_before_pct': 100.0 * float(np.max(np.abs(tension[before] - base))) / HOLD,
            'step_seen_after_ms': (float(reached[0] - t_handed) * 1e3 if reached.size
                                   else float('nan')),
            'step_freeze_ends_ms': (t_step_freeze + FREEZE - t_handed) * 1e3,
            'driver': tail.strip()}


# ------------------------------------------------------------------ boards apart

PORT = 43113
"""udp_multicast's port; the buses of `BoardsApart` take this and the ones after it."""
RECORD = 2_000_000
"""Command changes each boards' process keeps for the latency (bench_driver.latency)."""


BUS_KWARGS_ENV = 'BENCH_BOARDS_BUS_KWARGS'
"""The driver child's environment variable: JSON, python-can arguments by bus name."""


def per_bus_from_env() -> dict:
    """`canbus.parameters.from_parameters`'s ``per_bus`` that `BoardsApart.env` says."""
    return {b: {'bus_kwargs': kw} for b, kw in
            json.loads(os.environ.get(BUS_KWARGS_ENV, '{}')).items()}


EMULATOR_PROCESS_ENV = 'BENCH_EMULATOR_PROCESS'
"""Set in the driver child's environment: its emulated boards in processes of their own."""


def apart_from_env() -> dict:
    """`from_parameters`'s ``emulator_process`` as `BoardsInTheirProcesses.env` says."""
    return {'emulator_process': True} if os.environ.get(EMULATOR_PROCESS_ENV) else {}


def command_columns(emulators) -> dict:
    """The command logs of `emulators`, merged in time order, as columns (for JSON)."""
    log = sorted((c for e in emulators for c in e.command_log()), key=lambda c: c.timestamp)
    return {'t': [c.timestamp for c in log], 'node': [c.node_id for c in log],
            'duty': [c.duty for c in log], 'tension': [c.tension for c in log],
            'enable': [bool(c.enable) for c in log],
            'taken': [c.taken for c in log]}


def boards_child(spec: str) -> int:
    """One bus's boards on udp_multicast until SIGTERM; then their command log to a file.

    `spec`: JSON of ``nodes``, ``group``, ``port``, ``seed``, ``out`` (the file).
    """
    from tendon_actuator_driver.canbus.emulator import ActuatorBoardEmulator
    s = json.loads(spec)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    emu = ActuatorBoardEmulator(s['nodes'], s['group'], interface='udp_multicast',
                                bus_kwargs={'port': s['port']}, seed=s['seed'],
                                record_commands=RECORD)
    with emu:
        print('ready', flush=True)
        stop.wait()
    Path(s['out']).write_text(json.dumps(command_columns([emu])))
    return 0


class BoardsApart:
    """The emulated boards of each bus in a process of their own, on udp_multicast.

    `layout`: each actuator's bus (``<actuator>.bus``, every one named), actuator `i`
    at node id ``i + 1``. Bus `k` (in order of first use) is group 239.74.164.<k+1>, port
    ``PORT + k``: a udp_multicast socket takes every group's datagrams sent to its port,
    so each bus has its own. Needs a network namespace with multicast on loopback
    (`netns`, `reexec_in_netns`). The driver's side: ``params`` (its parameter values,
    boards' timeouts 0.5 s as when emulating: this host stalls processes for 100 ms now
    and then) and ``env`` (for its process: the port of each bus, which no parameter of
    the node's says; `per_bus_from_env` reads it). ``stop()`` gives the command log.
    """

    def __init__(self, layout, state_rate: float) -> None:
        self.buses = list(dict.fromkeys(layout))
        self.tmp = Path(f'/tmp/bench_boards_{os.getpid()}')
        self.tmp.mkdir(exist_ok=True)
        # Boards on a real (multicast) bus: the driver then enables on activation only if
        # told to (README: Safety, after a restart), as the bench needs.
        self.params: dict = {'can.emulate': False, 'can.status_timeout': 0.5,
                             'enable_on_activate': True}
        bus_kwargs = {}
        self.procs = []
        for i in range(len(layout)):
            self.params[f'act{i}.board_watchdog_timeout'] = 0.5
        for k, b in enumerate(self.buses):
            group = f'239.74.164.{k + 1}'
            self.params.update({f'can.{b}.interface': 'udp_multicast', f'can.{b}.channel': group})
            bus_kwargs[b] = {'port': PORT + k}
            spec = {'nodes': [i + 1 for i, x in enumerate(layout) if x == b], 'group': group,
                    'port': PORT + k, 'seed': k, 'out': str(self.tmp / f'{b}.json')}
            self.procs.append(subprocess.Popen(
                [sys.executable, __file__, '--boards-child', json.dumps(spec)],
                stdout=subprocess.PIPE, text=True, cwd=str(ROOT)))
        self.env = {BUS_KWARGS_ENV: json.dumps(bus_kwargs)}
        for proc in self.procs:
            if proc.stdout.readline().strip() != 'ready':
                self.stop()
                raise RuntimeError('a boards\' process did not start')

    @property
    def pids(self):
        return [p.pid for p in self.procs]

    def stop(self) -> dict:
        """Stop every boards' process; their command logs merged in time order (columns)."""
        for proc in self.procs:
            proc.send_signal(signal.SIGTERM)
        cols: dict = {}
        for b, proc in zip(self.buses, self.procs):
            proc.wait(30)
            f = self.tmp / f'{b}.json'
            if f.exists():
                for key, v in json.loads(f.read_text()).items():
                    cols.setdefault(key, []).extend(v)
                f.unlink()
        try:
            self.tmp.rmdir()
        except OSError:  # a file a process left (it did not stop as asked), kept to read
            pass
        order = np.argsort(cols.get('t', []), kind='stable')
        return {key: [v[i] for i in order] for key, v in cols.items()}


class BoardsInTheirProcesses:
    """The driver's own ``can.emulate:=true``: each bus's boards in a process of its own.

    No root: the node starts them itself (`canbus.emulator_process`, over a Unix socket
    pair) and they go with it. The same face as `BoardsApart` for `bench_driver.latency`:
    ``params``, ``env``, ``pids`` (the boards' processes of the node this process
    started, read once the node is up), ``stop()`` (None: the node's report carries the
    boards' command log).
    """

    params: dict = {}
    env = {EMULATOR_PROCESS_ENV: '1'}

    @property
    def pids(self):
        from tendon_actuator_driver.canbus.emulator_process import (boards_processes,
                                                                    child_pids)
        return [k for node in child_pids(os.getpid()) for k in boards_processes(node)]

    def stop(self):
        return None


# ------------------------------------------------------------------ (c) bus

def bus(n: int, state_rate: float, seconds: float = 2.0) -> dict:
    import can
    from tendon_actuator_driver.canbus import protocol as p
    from tendon_actuator_driver.canbus.can_backend import CanBackend
    from tendon_actuator_driver.core.errors import ConfigurationError
    names = [f'm{k}' for k in range(n)]
    try:
        be = CanBackend(names, list(range(1, n + 1)), emulate=True, locations=['board'] * n,
                        state_rates=[state_rate] * n, emulator_options={'seed': 1})
    except ConfigurationError as e:
        return {'n': n, 'rate': state_rate, 'refused': str(e)}
    budget = be.budget
    counts: dict = {}
    with be:
        sniff = can.Bus(channel=be.channel, interface='virtual', ignore_config=True)
        try:
            deadline = time.monotonic() + 5
            while not all(be.board_configured(i) for i in range(n)) and \
                    time.monotonic() < deadline:
                be.write_commands(np.full(n, 50.0), np.zeros(n), np.zeros(n, bool),
                                  np.ones(n, bool))
                time.sleep(0.001)
            while sniff.recv(0.0) is not None:
                pass
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                be.write_commands(np.full(n, 50.0), np.zeros(n), np.zeros(n, bool),
                                  np.ones(n, bool))
                msg = sniff.recv(0.001)
                while msg is not None:
                    kind = p.classify(msg.arbitration_id)
                    key = kind[0].value if kind else 'other'
                    counts[key] = counts.get(key, 0) + 1
                    msg = sniff.recv(0.0)
        finally:
            sniff.shutdown()
    per_s = {k: v / seconds for k, v in counts.items()}
    return {'n': n, 'rate': state_rate, 'worst_case_pct': budget.load * 100,
            'worst_case_frames_s': budget.total_frames_per_s, 'counted_frames_s': per_s,
            'counted_load_pct': sum(per_s.values()) * p.frame_bits_worst_case() / 1e4}


# ------------------------------------------------------------------ main

def netns() -> str:
    """A new network namespace with only loopback, multicast on it (ENVIRONMENT.md)."""
    ns = f'canlab{os.getpid()}'
    for cmd in (['ip', 'netns', 'add', ns], ['ip', 'netns', 'exec', ns, 'ip', 'link', 'set',
                                             'lo', 'up'],
                ['ip', 'netns', 'exec', ns, 'ip', 'link', 'set', 'lo', 'multicast', 'on'],
                ['ip', 'netns', 'exec', ns, 'ip', 'route', 'add', '224.0.0.0/4', 'dev', 'lo']):
        subprocess.run(cmd, check=True)
    return ns


def reexec_in_netns(flag: str) -> int:
    """Run this process's command again inside a new `netns`, with `flag` added.

    Every process it starts is then in the namespace too. The namespace is deleted after.
    """
    ns = netns()
    try:
        return subprocess.run(['ip', 'netns', 'exec', ns, sys.executable] + sys.argv
                              + [flag], check=False).returncode
    finally:
        subprocess.run(['ip', 'netns', 'del', ns], check=False)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--skip-freeze', action='store_true')
    ap.add_argument('--skip-latency', action='store_true')
    ap.add_argument('--latency-steps', type=int, default=200)
    ap.add_argument('--board-child', help=argparse.SUPPRESS)
    ap.add_argument('--driver-child', help=argparse.SUPPRESS)
    ap.add_argument('--boards-child', help=argparse.SUPPRESS)
    args, _ = ap.parse_known_args()
    if args.boards_child:
        return boards_child(args.boards_child)
    if args.board_child:
        return board_child(args.board_child)
    if args.driver_child:
        return driver_child(args.driver_child)
    print(f'load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores')
    if not args.skip_freeze:
        ns = netns()
        try:
            for location in ('board', 'host'):
                r = freeze(location, ns)
                print(f"(a) {location:5s}: 200 ms freeze at {r['hold']:.1f} N: largest "
                      f"deviation {r['max_dev_N']:.2f} N = {r['max_dev_pct']:.2f} % of 150 N "
                      f"(noise before: {r['noise_before_pct']:.2f} %); step handed 50 ms into "
                      f"a freeze reached the board after {r['step_seen_after_ms']:.0f} ms "
                      f"(freeze ended at {r['step_freeze_ends_ms']:.0f} ms); driver: "
                      f"{r['driver']}")
        finally:
            subprocess.run(['ip', 'netns', 'del', ns], check=False)
    if not args.skip_latency:
        import bench_driver
        for location in ('board', 'host'):
            r = bench_driver.latency(4, args.latency_steps, 0.05, location=location)
            lat, brd = r['latency'], r['to_board']
            print(f"(b) {location:5s}: publish -> frame on bus p50 {lat['p50']:.2f} ms, p99 "
                  f"{lat['p99']:.2f} ms; -> taken by the board p50 {brd['p50']:.2f} ms, p99 "
                  f"{brd['p99']:.2f} ms ({r['steps']} steps, {r['missing']} not found)")
    for n in (4, 8):
        for rate in (500.0, 1000.0):
            r = bus(n, rate)
            if 'refused' in r:
                print(f"(c) {n} actuators, {rate:.0f} Hz state: refused: {r['refused']}")
                continue
            counted = ', '.join(f'{k} {v:.0f}' for k, v in sorted(r['counted_frames_s'].items()))
            print(f"(c) {n} actuators, {rate:.0f} Hz state: worst case "
                  f"{r['worst_case_pct']:.1f} % ({r['worst_case_frames_s']:.0f} frames/s); "
                  f"counted {sum(r['counted_frames_s'].values()):.0f} frames/s = "
                  f"{r['counted_load_pct']:.1f} % ({counted})")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
