#!/usr/bin/env python3
"""The driver's cost from 4 to 32 actuators on their CAN buses (issue 12, item 5).

Eight board-mode actuators per classic 1 Mbit/s bus (``can.buses``, one emulated bus and
one I/O thread each), state at 500 Hz, the control loop at 1 kHz. Each count is run twice:

1. In this process (`bench_driver.emulated_backend`: the backend the `driver` executable
   builds, with its emulated boards, under the driver's `ControlLoop`, no ROS executor),
   every actuator holding 80 N: this process's CPU (the emulated boards run in it too, so
   an upper bound on the driver's), frames per second on each bus as measured (status
   frames the driver received plus the setpoint frames the boards counted, four boards a
   frame) beside its worst-case load from the bus budget, and the control deadlines
   missed (a cycle that starts more than one period late).
2. The driver node in its own process (`bench_driver.latency`, the `driver` entry point
   with the same buses), setpoints published by this process to one actuator after
   another: the setpoint latency per bus, from just before `publish()` here to the
   setpoint frame on the bus that carries the new tension (p50 / p99), the node
   process's CPU over the steps (from /proc, emulated boards included), and the control
   deadlines it missed over its whole run (start-up included).

Then "what one host can hold": the largest count whose node run kept its deadlines
(under 1 % of its cycles missed) with no actuator faulted, at the load average printed.

With ``--boards-apart`` only the node run is made, and the emulated boards are out of
the driver's process, as ``can.emulate:=true`` runs them: the node starts the boards of
each bus in a process of its own (`canbus.emulator_process`, a Unix socket pair; no
root). The node's CPU is then the driver's alone, the boards' processes' CPU is given
apart. After the setpoint steps, holding them, the same node run counts the state
messages it published over one second (by their stamps) against what its rates
configure, and stops each actuator once (``<a>/emergency_stop``, one every
``--spacing``): service call here to the frame that disables its board (p50 / p99; an
actuator already faulted, its board already disabled, gives no such frame: counted as
not found). Faults are those the node latched over its run less the stops.
Beside each count, the same setpoints go to a plain subscriber process
(`bench_driver.dds_floor`): what DDS and rclpy alone take on this host, in the same run.

With ``--boards-apart --netns`` (root; needs ``msgpack``) the boards run instead on
python-can's ``udp_multicast``: the bench runs itself again inside a
private network namespace with only loopback (`bench_board.reexec_in_netns`), starts the
boards of each bus in a process of their own (`bench_board.BoardsApart`, python-can's
``udp_multicast``, one group and port per bus), and the node gets
``can.<bus>.interface: udp_multicast``, ``can.<bus>.channel: <group>``, ``can.emulate:
false``. The node's CPU is then the driver's alone; the boards' processes' CPU is given
apart (they share the host's cores with the driver). The setpoint latency runs to the
kernel's receive stamp of the setpoint frame in the boards' process.

    tools/setup.sh python tools/bench_robot_bus.py [--counts 4 8 16 32] [--seconds 3]
        [--steps-per-actuator 8] [--spacing 0.02] [--boards-apart [--netns]]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Dict, List

from bench_driver import (BOARD_PER_BUS, HOLD, RATE, bus_layout, dds_floor,  # siblings
                          emulated_backend, hold_all, latency)

STATE_RATE = 500.0
KEPT = 0.01
"""A run keeps its deadlines when fewer than this fraction of its cycles missed theirs."""


def robot_layout(n: int) -> List[str]:
    """The bus of each of `n` actuators: bus0, bus1, ... of eight each (bus0 alone up to 8)."""
    on = bus_layout(n, BOARD_PER_BUS)
    return [b or 'bus0' for b in on]


def frames(be) -> Dict[str, tuple]:
    """(status frames received, setpoint frames sent) per bus, so far."""
    out = {}
    for b, x in be.buses.items():
        rx = sum(x.link_stats(i).status_frames for i in range(x.n))
        tx = sum(x.emulator.board(k).commands for k in x.node_ids) // 4  # 4 boards a frame
        out[b] = (rx, tx)
    return out


def in_process(n: int, seconds: float) -> dict:
    """Run 1 of the module doc, for `n` actuators over `seconds`."""
    from tendon_actuator_driver.runtime.control_loop import ControlLoop
    from tendon_actuator_driver.runtime.params import default_settings

    names = [f'act{i}' for i in range(n)]
    be = emulated_backend(names, robot_layout(n), 'board', STATE_RATE)
    be.open()
    try:
        settings = []
        for _ in names:
            s = default_settings()
            s.state_rate = STATE_RATE
            settings.append(s)
        loop = ControlLoop(be, settings, rate=RATE)
        loop.start()
        try:
            hold_all(loop, names, HOLD, timeout=20.0)
            time.sleep(1.0)
            c = loop.counters
            cycles0, missed0 = c.cycles, c.deadlines_missed
            f0, cpu0, t0 = frames(be), time.process_time(), time.monotonic()
            time.sleep(seconds)
            wall = time.monotonic() - t0
            cpu = (time.process_time() - cpu0) / wall
            f1 = frames(be)
            cycles, missed = c.cycles - cycles0, c.deadlines_missed - missed0
            faults = int((loop.faults != 0).sum())
        finally:
            loop.stop()
    finally:
        be.close()
    return {'cpu': cpu, 'missed': missed, 'cycles': cycles, 'faults': faults,
            'fps': {b: (sum(f1[b]) - sum(f0[b])) / wall for b in f1},
            'status': {b: (f1[b][0] - f0[b][0]) / wall / (STATE_RATE * be.buses[b].n)
                       for b in f1},
            'load': {b: x.budget.load for b, x in be.buses.items()}}


def through_node(n: int, steps: int, spacing: float, apart: str = '') -> dict:
    """Run 2 of the module doc: `steps` setpoints, one every `spacing` s.

    `apart`: the boards in a process per bus, 'ipc' as the node runs them
    (`bench_board.BoardsInTheirProcesses`), then states and emergency stops too; 'netns'
    on udp_multicast (`bench_board.BoardsApart`).
    """
    boards = None
    if apart == 'netns':
        from bench_board import BoardsApart  # sibling
        boards = BoardsApart(robot_layout(n), STATE_RATE)
    elif apart:
        from bench_board import BoardsInTheirProcesses  # sibling
        boards = BoardsInTheirProcesses()
    r = latency(n, steps, spacing, location='board', on=robot_layout(n), state_rate=STATE_RATE,
                boards=boards, after=1.0 if apart == 'ipc' else 0.0)
    loop = r['loop']
    return {'by_bus': r['by_bus'], 'latency': r['latency'], 'cpu': r['cpu'],
            'boards_cpu': r['boards_cpu'], 'states': r['states'], 'estop': r['estop'],
            'missing': r['missing'], 'steps': r['steps'], 'cycles': loop['cycles'],
            'missed': loop['missed'], 'faults': loop['faults_latched'], 'log': r['log']}


def loadavg() -> str:
    return ' '.join(f'{x:.2f}' for x in os.getloadavg())


def print_fd_budget() -> None:
    """Issue 12's FD goal, computed by the bus budget the driver checks at configure."""
    from tendon_actuator_driver.canbus.protocol.budget import (ActuatorTraffic, BOARD,
                                                               bus_budget)
    print('CAN FD, 1 Mbit/s arbitration, 5 Mbit/s data, 16 board-mode actuators on one bus '
          '(worst case, computed; goal <= 70 % at 1 kHz state):')
    for rate in (1000.0, 500.0):
        cells = []
        for status in ('group', 'board'):
            b = bus_budget([ActuatorTraffic(k, BOARD, rate) for k in range(1, 17)], RATE,
                           fd=True, data_bitrate=5e6, group_status=status == 'group')
            per = 'per group of four' if status == 'group' else 'per board'
            cells.append(f'{b.load:.1%} with one STATUS {per}')
        print(f'  state {rate:g} Hz: ' + '; '.join(cells))


def worst_case_loads(n: int) -> List[float]:
    """The worst-case load of each bus of `n` actuators, by the driver's bus budget."""
    names = [f'act{i}' for i in range(n)]
    be = emulated_backend(names, robot_layout(n), 'board', STATE_RATE)
    return [x.budget.load for x in be.buses.values()]


def load_text(loads: List[float]) -> str:
    if len(loads) > 1 and len(set(round(x, 3) for x in loads)) == 1:
        return f'{loads[0]:.0%} each'
    return ', '.join(f'{x:.0%}' for x in loads)


def latency_text(b: dict) -> str:
    """A node run's setpoint latency p50 / p99 per bus (ms), and the steps not found."""
    lat = ', '.join(f'{x["p50"]:.1f} / {x["p99"]:.1f}' for x in b['by_bus'].values())
    return lat + (f" ({b['missing']} of {b['steps']} steps not found)" if b['missing'] else '')


def kept(b: dict) -> bool:
    """A node run kept its deadlines (under `KEPT` of its cycles missed), no fault."""
    return b['missed'] < KEPT * max(b['cycles'], 1) and not b['faults']


def node_run(n: int, args) -> dict:
    """The node run of `n` actuators; ``{'error': ...}`` if the node never came up."""
    try:
        apart = ('netns' if args.netns else 'ipc') if args.boards_apart else ''
        return through_node(n, args.steps_per_actuator * n, args.spacing, apart)
    except RuntimeError as e:  # the node never had every actuator measured and driving
        return {'error': str(e)}


APART_HEADER = ('| actuators | buses | node CPU, driver alone (% of one core) | boards\' '
                'processes CPU, sum (per process) | worst-case load per bus | deadlines '
                'missed | setpoint latency p50 / p99 per bus (ms) | faults |')


IPC_HEADER = ('| actuators | buses | driver CPU (% of one core) | boards\' processes CPU, '
              'sum (per process) | states delivered / configured | setpoint publish -> '
              'frame p50 / p99 per bus (ms) | DDS alone p50 / p99 (ms) | emergency stop -> '
              'frame p50 / p99 (ms) | deadlines missed | faults besides the stops |')


def ipc_row(n: int, b: dict, dds: dict) -> str:
    """A table row of ``--boards-apart``: node run `b` and DDS floor `dds` of `n`."""
    buses = len(set(robot_layout(n)))
    floor = f"{dds['p50']:.1f} / {dds['p99']:.1f}"
    if 'error' in b:
        return f"| {n} | {buses} | - | - | - | node not up: {b['error']} | {floor} | - | - | - |"
    per = ', '.join(f'{x * 100:.0f}' for x in b['boards_cpu'])
    st, e = b['states'], b['estop']
    stops = f"{e['p50']:.1f} / {e['p99']:.1f}" + (
        f" ({e['of'] - e['count']} of {e['of']} not found)" if e['count'] < e['of'] else '')
    return (f"| {n} | {buses} | {b['cpu'] * 100:.0f} | {sum(b['boards_cpu']) * 100:.0f} "
            f"({per}) | {st['delivered']} / {st['configured']:.0f} "
            f"({st['delivered'] / st['configured']:.1%}) | {latency_text(b)} | {floor} | "
            f"{stops} | {b['missed']} of {b['cycles']} | {b['faults'] - e['of']} |")


def apart_row(n: int, b: dict) -> str:
    """A table row of ``--boards-apart``: the node run `b` of `n` actuators."""
    buses = len(set(robot_layout(n)))
    if 'error' in b:
        return f"| {n} | {buses} | - | - | - | - | node not up: {b['error']} | - |"
    per = ', '.join(f'{x * 100:.0f}' for x in b['boards_cpu'])
    return (f"| {n} | {buses} | {b['cpu'] * 100:.0f} | {sum(b['boards_cpu']) * 100:.0f} "
            f"({per}) | {load_text(worst_case_loads(n))} | {b['missed']} of {b['cycles']} | "
            f"{latency_text(b)} | {b['faults']} |")


HEADER = ('| actuators | buses | CPU, in-process / node (% of one core) | frames/s per bus, '
          'measured (status received, % of 500 Hz) | worst-case load per bus | deadlines '
          'missed, in-process / node | setpoint latency p50 / p99 per bus (ms) | faults, '
          'in-process / node |')


def row(n: int, a: dict, b: dict) -> str:
    """A table row: the in-process run `a` and the node run `b` of `n` actuators."""
    if 'error' in b:
        return (f"| {n} | {len(a['fps'])} | {a['cpu'] * 100:.0f} / - | - | - | "
                f"{a['missed']} of {a['cycles']} / - | node not up: {b['error']} | "
                f"{a['faults']} / - |")
    fps = ', '.join(f'{x:.0f}' for x in a['fps'].values()) + ' (' + ', '.join(
        f'{x:.0%}' for x in a['status'].values()) + ')'
    load = load_text(list(a['load'].values()))
    return (f"| {n} | {len(a['fps'])} | {a['cpu'] * 100:.0f} / {b['cpu'] * 100:.0f} | "
            f"{fps} | {load} | {a['missed']} of {a['cycles']} / {b['missed']} of "
            f"{b['cycles']} | {latency_text(b)} | {a['faults']} / {b['faults']} |")


def verdict(args, held: List[int]) -> int:
    print()
    print(f'load average at the end: {loadavg()}')
    if held:
        print(f'What this host held: up to {max(held)} actuators on '
              f'{len(set(robot_layout(max(held))))} buses kept the node\'s control deadlines '
              f'(under {KEPT:.0%} of cycles missed) with no fault; kept at: '
              f'{", ".join(map(str, held))}.')
    else:
        print(f'What this host held: none of the counts run kept the node\'s control '
              f'deadlines (under {KEPT:.0%} of cycles missed, no fault) at this load, not '
              f'even {min(args.counts)}: the host, not the buses (each within its budget), '
              'is the limit here.')
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--counts', type=int, nargs='+', default=[4, 8, 16, 32])
    ap.add_argument('--seconds', type=float, default=3.0,
                    help='length of each in-process run (s)')
    ap.add_argument('--steps-per-actuator', type=int, default=8,
                    help='setpoint steps per actuator in each node run')
    ap.add_argument('--spacing', type=float, default=0.02,
                    help='time between setpoint publications (s)')
    ap.add_argument('--boards-apart', action='store_true',
                    help='node runs only, the boards of each bus in a process of their own '
                    '(root)')
    ap.add_argument('--netns', action='store_true',
                    help='with --boards-apart: the boards on udp_multicast in a private '
                    'network namespace (root)')
    ap.add_argument('--in-netns', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.netns and not args.boards_apart:
        ap.error('--netns goes with --boards-apart')
    if args.netns and not args.in_netns:
        from bench_board import reexec_in_netns  # sibling
        return reexec_in_netns('--in-netns')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(101 + os.getpid() % 100))
    sys.setswitchinterval(1e-4)  # as the driver's entry point does
    print(f'host: {os.cpu_count()} CPUs, load average {loadavg()} (other users\' work '
          'included)')
    print(f'board mode, state {STATE_RATE:g} Hz, loop {RATE:g} Hz, {BOARD_PER_BUS} actuators '
          'per 1 Mbit/s bus; in-process runs '
          f'{args.seconds:g} s at {HOLD:g} N; node runs {args.steps_per_actuator} steps per '
          f'actuator, one every {args.spacing * 1e3:g} ms')
    print()
    if args.netns:
        print('boards apart: the driver node in one process, the boards of each bus in '
              'another (udp_multicast in a network namespace with only loopback); '
              'no in-process runs')
    elif args.boards_apart:
        print('boards apart: the driver node (can.emulate:=true) in one process, the '
              'boards of each bus in a process the node started (a Unix socket pair); '
              'no in-process runs')
    else:
        print_fd_budget()
    print()
    ipc = args.boards_apart and not args.netns
    print(IPC_HEADER if ipc else APART_HEADER if args.boards_apart else HEADER)
    print('|---' * (10 if ipc else 8) + '|')
    held = []
    for n in args.counts:
        a = None if args.boards_apart else in_process(n, args.seconds)
        b = node_run(n, args)
        if ipc:
            print(ipc_row(n, b, dds_floor(args.steps_per_actuator * n, args.spacing)),
                  flush=True)
        else:
            print(apart_row(n, b) if a is None else row(n, a, b), flush=True)
        if 'error' not in b and kept(b):
            held.append(n)
    return verdict(args, held)


if __name__ == '__main__':
    raise SystemExit(main())
