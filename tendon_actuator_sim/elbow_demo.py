"""`ros2 run tendon_actuator elbow_demo`: move the elbow twin to joint angles by tensions.

A robot user's controller, as small as it gets: an rclpy node that reads the robot's
joints on `joint_states` and the actuators' `<a>/state`, and publishes nothing but
`biceps/tension_command` and `triceps/tension_command`. Its law is a joint-space PD with
a co-contraction floor and the forearm's gravity as feedforward (`joint_pd.py`); no
tension it sends is below the pretension or above the actuators' limit. It starts the sim
with `config/elbow.yaml` (unless `--no-sim`: then it drives a sim already running), goes
through a list of joint angles, prints how close each got, and plots joint angle,
tensions and the lengths reeled in over time to a PNG (`--video FILE`: the sim also
renders the robot to FILE, `sim.record_video`).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from tendon_actuator_msgs.msg import ActuatorState

from tendon_actuator_driver.lab.processes import SimProcess, default_sim_config
from tendon_actuator_driver.runtime.signals import stop_on_signal

from .joint_pd import JointPdGains, antagonist_tensions

#: The elbow model's numbers (models/elbow.xml): moment arm (m), m g l (N m).
MOMENT_ARM = 0.02
GRAVITY_TORQUE = 1.0 * 9.81 * 0.15
#: Gains the actuators' tension loops can follow (kp = 20 N m/rad already oscillates).
GAINS = JointPdGains(kp=10.0, kd=0.5, floor=30.0, pretension=10.0, max_tension=250.0)


class ElbowClient(Node):
    """Joint-space PD on the elbow through the biceps' and triceps' tension commands."""

    def __init__(self, gains: JointPdGains = GAINS, joint: str = 'elbow',
                 context=None) -> None:
        super().__init__('elbow_demo', context=context)
        self.gains = gains
        self.joint = joint
        self.target = 0.0
        self.rows: List[tuple] = []      # t, q, flexor cmd, extensor cmd, tensions, lengths
        self.state: Dict[str, Optional[ActuatorState]] = {'biceps': None, 'triceps': None}
        self._pubs = {n: self.create_publisher(Float64, f'{n}/tension_command', 10)
                      for n in self.state}
        for n in self.state:
            self.create_subscription(ActuatorState, f'{n}/state',
                                     lambda m, n=n: self.state.__setitem__(n, m), 10)
        self.create_subscription(JointState, 'joint_states', self.joint_state_callback, 10)

    def ready(self) -> bool:
        """True once joints and both actuators' measured states have come in."""
        return bool(self.rows) and all(s is not None and s.measured
                                       for s in self.state.values())

    def joint_state_callback(self, msg: JointState) -> None:
        """One control step per joint state: PD plus gravity, split over the pair."""
        if self.joint not in msg.name:
            return
        k = list(msg.name).index(self.joint)
        q, qdot = msg.position[k], msg.velocity[k]
        flexor, extensor = antagonist_tensions(q, qdot, self.target, MOMENT_ARM, self.gains,
                                               GRAVITY_TORQUE * np.cos(q))
        self._pubs['biceps'].publish(Float64(data=float(flexor)))
        self._pubs['triceps'].publish(Float64(data=float(extensor)))
        b, t = self.state['biceps'], self.state['triceps']
        tension = (b.tension, t.tension) if b and t else (np.nan, np.nan)
        length = (b.tendon_length, t.tendon_length) if b and t else (np.nan, np.nan)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.rows.append((stamp, q, self.target, float(flexor), float(extensor), *tension,
                          *length))


#: The third panel's label. The state's `tendon_length` is the length the spool has
#: reeled in (the observer's), which rises as the tendon's path shortens: the opposite
#: sign of MuJoCo's tendon length (the path's), which falls as the muscle shortens.
LENGTH_LABEL = 'reeled in (mm):\ntendon_length'


def plot(rows: np.ndarray, path: Path) -> List[str]:
    """Joint angle, tensions and lengths reeled in against time, one panel each, to PNG.

    Returns the panels' y labels.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    t = rows[:, 0] - rows[0, 0]
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    ax[0].plot(t, np.degrees(rows[:, 1]), label='elbow angle')
    ax[0].plot(t, np.degrees(rows[:, 2]), '--', label='target')
    ax[0].set_ylabel('angle (deg)')
    ax[1].plot(t, rows[:, 5], label='biceps tension')
    ax[1].plot(t, rows[:, 6], label='triceps tension')
    ax[1].plot(t, rows[:, 3], ':', label='biceps command')
    ax[1].plot(t, rows[:, 4], ':', label='triceps command')
    ax[1].set_ylabel('tension (N)')
    ax[2].plot(t, rows[:, 7] * 1e3, label='biceps')
    ax[2].plot(t, rows[:, 8] * 1e3, label='triceps')
    ax[2].set_ylabel(LENGTH_LABEL)
    ax[2].set_title('length reeled in by each spool (rises as its tendon shortens; '
                    "MuJoCo's tendon length falls)", fontsize='small')
    ax[2].set_xlabel('simulated time (s)')
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc='upper right', fontsize='small')
    fig.suptitle('elbow twin: joint-space PD by antagonistic tensions')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    labels = [a.get_ylabel() for a in ax]
    plt.close(fig)
    return labels


def sim_config(video: Optional[Path]) -> Path:
    """`config/elbow.yaml`, or a copy of it that also records a video to `video`."""
    config = default_sim_config().parent / 'elbow.yaml'
    if video is None:
        return config
    import tempfile
    import yaml
    doc = yaml.safe_load(config.read_text())
    doc['/**']['ros__parameters']['sim.record_video'] = str(video.resolve())
    out = Path(tempfile.mkdtemp(prefix='elbow_demo_')) / 'elbow.yaml'
    out.write_text(yaml.safe_dump(doc))
    return out


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--targets', type=float, nargs='+', default=[0.0, 0.6, -0.4, 0.9],
                        help='joint angles to go to, in turn (rad)')
    parser.add_argument('--hold', type=float, default=3.0,
                        help='simulated time at each angle (s)')
    parser.add_argument('--plot', type=Path, default=Path('out/elbow_demo.png'),
                        help='where to write the figure')
    parser.add_argument('--no-sim', action='store_true',
                        help='drive a sim that is already running instead of starting one')
    parser.add_argument('--video', type=Path, default=None,
                        help="render the robot offscreen to this file (the sim's "
                        'sim.record_video: .gif; .mp4 with ffmpeg; else PNG frames)')
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv or sys.argv)[1:])
    if not all(-1.1 <= q <= 1.1 for q in args.targets):
        parser.error('targets must lie within the elbow range, -1.1..1.1 rad')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if args.video is not None and args.no_sim:
        parser.error('--video records from the sim it starts: not with --no-sim')
    sim = None if args.no_sim else SimProcess(sim_config(args.video))
    rclpy.init()
    node = ElbowClient()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        with stop_on_signal():
            deadline = time.monotonic() + 30.0
            while not node.ready():
                if sim is not None:
                    sim.check()
                if time.monotonic() > deadline:
                    print('elbow_demo: no joint states and actuator states from the sim',
                          file=sys.stderr)
                    return 1
                executor.spin_once(timeout_sec=0.05)
            print(f'{"target deg":>10} {"reached deg":>11} {"error deg":>9} '
                  f'{"biceps N":>9} {"triceps N":>9}')
            ok = True
            for target in args.targets:
                node.target = target
                end = node.rows[-1][0] + args.hold
                while node.rows[-1][0] < end:
                    if sim is not None:
                        sim.check()
                    executor.spin_once(timeout_sec=0.05)
                last = np.array(node.rows[-20:])
                q = float(np.mean(last[:, 1]))
                error = q - target
                ok &= abs(error) < 0.05
                print(f'{np.degrees(target):10.1f} {np.degrees(q):11.1f} '
                      f'{np.degrees(error):9.2f} {np.mean(last[:, 5]):9.1f} '
                      f'{np.mean(last[:, 6]):9.1f}', flush=True)
            rows = np.array(node.rows)
            commands = rows[:, 3:5]
            plot(rows, args.plot)
            print(f'\ntension commands {commands.min():.1f}..{commands.max():.1f} N '
                  f'(pretension {GAINS.pretension:g} N, limit {GAINS.max_tension:g} N)')
            low = int(np.argmin(rows[:, 1]))
            print(f'plot: {args.plot}; lowest angle {np.degrees(rows[low, 1]):.1f} deg, '
                  f'{rows[low, 0] - rows[0, 0]:.2f} s after the start')
            print('every angle reached within 0.05 rad' if ok else
                  'some angle was not reached within 0.05 rad')
            return 0 if ok else 1
        return 130  # stopped by Ctrl-C
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        if sim is not None:
            if args.video is not None and sim.process.poll() is None:
                # The sim renders what is left of the video before it exits: let it.
                sim.process.send_signal(signal.SIGINT)
                try:
                    sim.process.wait(300)
                except subprocess.TimeoutExpired:
                    pass
                print(f'video: {args.video}')
            sim.stop()


if __name__ == '__main__':
    raise SystemExit(main())
