#!/usr/bin/env python3
"""Measure the robot twin: the core stepping loop without ROS, and the sim node over it.

1. Without ROS: the elbow (2 actuators) and the 16-tendon hand, each actuator under the
   node's tension controller, stepped at 1 kHz as fast as one core goes; printed as
   simulated seconds per wall-clock second (over the whole run, per CPU second, and in
   the run's fastest 0.1 s), beside the bench-only plant (fixed springs) at the same
   actuator count; then the elbow's step taken apart, in microseconds per piece, and
   the sim backend's cost per control cycle at 16 actuators (what the node spends in it).
2. The sim node pinned to one core, 1 kHz control, state at 200 Hz per actuator, every
   actuator under closed-loop control at 30 N: with the hand model (16 actuators, joint
   states at 100 Hz) and the bench-only sim with 16 actuators. From /diagnostics: control
   cycles per second, deadlines missed, states published; from /proc: the node's CPU.

    tools/setup.sh python tools/bench_robot.py [--seconds 5] [--core 0]
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tools'))
from bench_sim import cpu_seconds  # noqa: E402


# ----------------------------------------------------------------------- 1. without ROS
def core_loop_rate(model, tendons, seconds: float, control: bool) -> tuple:
    """Simulated seconds per wall second and per CPU second of this process.

    The step: the plant (+ model) and its sensors; `control`: the controller too.
    """
    from tendon_actuator_driver.core.controller import TensionController, TUNED
    from tendon_actuator_driver.core.plant import Plant
    n = len(tendons)
    if model is None:
        plant = Plant(n, seed=1, slack=0.002)
        step = plant.step
    else:
        from tendon_actuator_sim.robot import RobotTwin
        twin = RobotTwin(model, tendons, seed=1, slack=0.002)
        plant, step = twin.plant, twin.step
    controller = TensionController(n, TUNED)
    on = np.ones(n, dtype=bool)
    setpoint = np.full(n, 30.0)
    duty = np.full(n, 30.0 * TUNED.kff)     # open loop: the feedforward's duty for 30 N
    windows = max(1, int(seconds * 10))    # of 100 steps, 0.1 s simulated
    fastest = math.inf
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(windows):
        w0 = time.perf_counter()
        for _ in range(100):
            sensors = plant.sensors()
            if control:
                duty = controller.update(setpoint, sensors.load_cell_v * 100.0 - 50.0,
                                         plant.spool_velocity * 0.004, on, 1e-3)
            step(duty)
        fastest = min(fastest, time.perf_counter() - w0)
    simulated = windows * 0.1
    return (simulated / (time.perf_counter() - t0), simulated / (time.process_time() - c0),
            0.1 / fastest)


def best_us(fn, calls: int) -> float:
    """Microseconds per call of `fn`: the best of 7 runs of `calls` calls, in CPU time."""
    runs = []
    for _ in range(7):
        c0 = time.process_time()
        for _ in range(calls):
            fn()
        runs.append(time.process_time() - c0)
    return min(runs) / calls * 1e6


def elbow_pieces(calls: int = 1000) -> list:
    """Take the elbow's loop apart: (piece, microseconds per call) for each piece.

    Each is the best of 7 runs of `calls` calls in CPU time, from a state the controlled
    loop reached.
    """
    import mujoco
    from tendon_actuator_driver.core.controller import TensionController, TUNED
    from tendon_actuator_sim.robot import RobotTwin
    twin = RobotTwin('elbow', ['biceps', 'triceps'], seed=1, slack=0.002)
    plant, m, d = twin.plant, twin.model, twin.data
    controller = TensionController(2, TUNED)
    on, setpoint = np.ones(2, dtype=bool), np.full(2, 30.0)

    def loop():
        s = plant.sensors()
        twin.step(controller.update(setpoint, s.load_cell_v * 100.0 - 50.0,
                                    plant.spool_velocity * 0.004, on, 1e-3))
    for _ in range(1000):
        loop()
    s = plant.sensors()
    y, v = s.load_cell_v * 100.0 - 50.0, plant.spool_velocity * 0.004
    duty = controller.update(setpoint, y, v, on, 1e-3)
    length = d.ten_length[0:2] - twin.path_length0
    velocity = d.ten_velocity[0:2].copy()

    def best(fn):
        return best_us(fn, calls)
    # MuJoCo is timed on a copy of the robot's state, so it does not move the twin on.
    pieces = [('Plant.sensors', best(plant.sensors)),
              ('TensionController.update', best(
                  lambda: controller.update(setpoint, y, v, on, 1e-3))),
              ('Plant.step (far end)', best(lambda: plant.step(duty, length, velocity)))]
    d2 = mujoco.MjData(m)
    d2.qpos[:], d2.qvel[:], d2.ctrl[:] = d.qpos, d.qvel, d.ctrl
    mujoco.mj_forward(m, d2)
    pieces.append(('MuJoCo mj_step2 + mj_step1', best(
        lambda: (mujoco.mj_step2(m, d2), mujoco.mj_step1(m, d2)))))
    pieces.append(('RobotTwin.step', best(lambda: twin.step(duty))))
    pieces.append(('whole loop, with controller', best(loop)))
    return pieces


def backend_cycle(model, names: list, calls: int = 1000) -> float:
    """Microseconds of one sim backend cycle, `read` + `write_commands`, in board mode.

    What the sim node's loop spends in its backend per control cycle: the boards' law
    (observer, setpoint watchdog, controller), the plant and, with `model`, the robot;
    every actuator at 30 N, best of 7 runs of `calls` cycles in CPU time.
    """
    from tendon_actuator_driver.core.controller import TUNED
    from tendon_actuator_sim.sim_backend import SimBackend
    n = len(names)
    if model is None:
        backend = SimBackend(names, 1e-3, seed=1, slack=[0.002] * n)
    else:
        from tendon_actuator_sim.robot_backend import RobotSimBackend
        backend = RobotSimBackend(names, 1e-3, model, names, seed=1, slack=[0.002] * n)
    backend.open()
    for i in range(n):
        backend.configure_actuator(i, {
            'kp': TUNED.kp, 'ki': TUNED.ki, 'kff': TUNED.kff, 'kv': TUNED.kv,
            'i_limit': TUNED.i_limit, 'i_band': TUNED.i_band, 'duty_limit': 1.0,
            'load_cell_gain': 100.0, 'load_cell_offset': 0.5, 'max_setpoint_rate': 5000.0,
            'setpoint_hold': 0.5})
    tension, duty = np.full(n, 30.0), np.zeros(n)
    duty_mode, enable = np.zeros(n, dtype=bool), np.ones(n, dtype=bool)

    def cycle():
        backend.read()
        backend.write_commands(tension, duty, duty_mode, enable)
    for _ in range(500):
        cycle()
    us = best_us(cycle, calls)
    backend.close()
    return us


# ----------------------------------------------------------------------- 2. the node
def run_node(params: dict, names: list, seconds: float, core: int) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    cfg = Path(tempfile.mkdtemp()) / 'bench.yaml'
    cfg.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
    proc = subprocess.Popen(
        ['taskset', '-c', str(core), sys.executable, '-m', 'tendon_actuator_sim.main',
         '--ros-args', '--params-file', str(cfg), '--log-level', 'warn'], cwd=str(ROOT))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_robot', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    diag, joints = {}, [0]

    def on_diag(msg):
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            values['arrived'] = time.monotonic()
            diag[st.hardware_id] = values

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    node.create_subscription(JointState, '/joint_states',
                             lambda m: joints.__setitem__(0, joints[0] + 1), 100)
    pubs = [node.create_publisher(Float64, f'/{a}/tension_command', 1) for a in names]
    deadline = time.monotonic() + 60
    while len(diag) < len(names) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    for p in pubs:
        p.publish(Float64(data=30.0))
    executor.spin_once(timeout_sec=0.5)
    first = names[0]
    start = dict(diag[first])
    c0, t0 = cpu_seconds(proc.pid), time.monotonic()
    joints[0] = 0
    while time.monotonic() - t0 < seconds:
        executor.spin_once(timeout_sec=0.01)
    c1, t1 = cpu_seconds(proc.pid), time.monotonic()
    joint_count = joints[0]
    before = diag[first]['control cycles']
    wait = time.monotonic() + 3
    while diag[first]['control cycles'] == before and time.monotonic() < wait:
        executor.spin_once(timeout_sec=0.05)
    end = diag[first]
    proc.send_signal(signal.SIGINT)
    proc.wait(20)
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    span = end['arrived'] - start['arrived']

    def delta(key):
        return int(end[key]) - int(start[key])
    wall = t1 - t0
    return {'cpu': (c1 - c0) / wall, 'cycles_per_s': delta('control cycles') / span,
            'missed': delta('control deadlines missed'),
            'state_rate': delta('state messages published') / span / len(names),
            'dropped': int(end['state messages dropped']),
            'joint_rate': joint_count / wall}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--core', type=int, default=0, help='core the node is pinned to')
    parser.add_argument('--no-node', action='store_true', help='part 1 only')
    args = parser.parse_args()
    from tendon_actuator_sim.hand_model import tendon_names
    hand = tendon_names()

    load = os.getloadavg()
    print(f'host: {os.cpu_count()} cores, load average {load[0]:.1f} {load[1]:.1f} '
          f'{load[2]:.1f} (other work on the host slows every figure below)')
    print('\n1. core stepping loop without ROS, 1 kHz: the step (plant, model, sensors),')
    print('   then with the tension controller on every actuator as well; simulated seconds')
    print('   per wall-clock second over the run, per CPU second of this process, and in')
    print("   the run's fastest 0.1 s (the nearest to a core of its own)")
    print(f'{"what":<28} {"actuators":>9} {"x real time":>11} {"(CPU)":>7} {"(best)":>7} '
          f'{"with controller":>15} {"(CPU)":>7} {"(best)":>7}')
    for label, model, tendons in [('elbow twin (MuJoCo)', 'elbow', ['biceps', 'triceps']),
                                  ('bench plant (springs)', None, ['a', 'b']),
                                  ('hand16 twin (MuJoCo)', 'hand16', hand),
                                  ('bench plant (springs)', None, hand)]:
        bare = core_loop_rate(model, tendons, args.seconds, control=False)
        full = core_loop_rate(model, tendons, args.seconds, control=True)
        print(f'{label:<28} {len(tendons):9d} {bare[0]:11.1f} {bare[1]:7.1f} {bare[2]:7.1f} '
              f'{full[0]:15.1f} {full[1]:7.1f} {full[2]:7.1f}', flush=True)
    print('\n   the elbow loop by piece, us per call (best of 7 x 1000 calls, CPU time);')
    print('   20x real time is 50 us per loop')
    for piece, us in elbow_pieces():
        print(f'   {piece:<34} {us:7.1f}')
    print('\n   the sim backend per control cycle (read + write_commands: boards\' law, plant,')
    print('   model), 16 actuators at 30 N, us (best of 7 x 1000 cycles, CPU time)')
    for label, model in [('hand16 twin (MuJoCo)', 'hand16'), ('bench sim (springs)', None)]:
        print(f'   {label:<34} {backend_cycle(model, hand):7.1f}', flush=True)
    if args.no_node:
        return 0

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(101 + os.getpid() % 100))
    os.sched_setaffinity(0, {1 - args.core} if os.cpu_count() > 1 else {0})
    print(f'\n2. sim node on core {args.core}, 1 kHz control, state at 200 Hz per actuator, '
          f'{args.seconds:g} s per run')
    print(f'{"what":<28} {"actuators":>9} {"node CPU %":>10} {"cycles/s":>9} {"late":>5} '
          f'{"state Hz/act":>12} {"dropped":>7} {"joint_states Hz":>15}  real time?')
    base = {'actuators': hand, 'control_rate': 1000.0, 'sim.seed': 1,
            'diagnostics_rate': 10.0}
    for n in hand:
        base[f'{n}.state_rate'] = 200.0
    for label, extra in [('hand16 twin (MuJoCo)', {'sim.model': 'hand16'}),
                         ('bench sim (springs)', {})]:
        r = run_node({**base, **extra}, hand, args.seconds, args.core)
        ok = r['cycles_per_s'] >= 990 and r['state_rate'] >= 196 and r['cpu'] < 0.95 \
            and r['dropped'] == 0
        print(f'{label:<28} {len(hand):9d} {r["cpu"] * 100:10.1f} {r["cycles_per_s"]:9.0f} '
              f'{r["missed"]:5d} {r["state_rate"]:12.1f} {r["dropped"]:7d} '
              f'{r["joint_rate"]:15.1f}  {"yes" if ok else "no"}', flush=True)
    print('(real time: 1000 cycles a second, every state published at its rate, less than '
          'the one core; late: cycles that started over a period late)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
