"""The sim backend over a robot twin: the actuators' plants pull a MuJoCo model's tendons.

`RobotSimBackend` is the bench's `SimBackend` with the fixed springs replaced by the
robot (`robot.py`): the node, the control loop and every actuator interface are the
same. Built by `SimBackendFactory` when `sim.model` names a model. Given the node, it
also publishes the robot's joints on `joint_states` (sensor_msgs/JointState: the model's
1-dof joints by their names, position in rad or m, velocity in rad/s or m/s, effort the
tendons' tensions projected on each joint, N m or N: MuJoCo's `qfrc_actuator`, no passive
force), stamped on the control loop's clock like the actuators' states (the simulated
time that /clock publishes), at `sim.joint_state_rate` of simulated time. With
`sim.viewer` or `sim.record_video` it shows the robot (`video.py`).
"""

from __future__ import annotations

import threading
from typing import Dict, List, Optional, Sequence

import mujoco
import numpy as np
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from sensor_msgs.msg import JointState

from tendon_actuator_driver.core.plant import PlantParams
from tendon_actuator_driver.runtime.node import STATE_QOS

from .robot import RobotTwin, load_model, model_actuators, model_path
from .sim_backend import SimBackend
from .video import VideoRecorder, Viewer, check_display, writer_kind


class RobotSimBackend(SimBackend):
    """Simulated actuators whose tendons drive a MuJoCo model of the robot."""

    def __init__(self, names: Sequence[str], dt: float, model: str,
                 tendons: Sequence[str], params: Optional[Sequence[PlantParams]] = None,
                 slack: Optional[Sequence[float]] = None, seed: Optional[int] = None,
                 real_time_factor: float = 1.0, publish_clock: bool = False,
                 clock_rate: float = 1000.0, node=None, joint_states_topic: str = '',
                 joint_state_rate: float = 100.0, strip_actuators: bool = False,
                 viewer: bool = False, record_video: str = '',
                 video_rate: float = 10.0) -> None:
        super().__init__(names, dt, params=params, slack=slack, seed=seed,
                         real_time_factor=real_time_factor, publish_clock=publish_clock,
                         clock_rate=clock_rate)
        self.model_path = model_path(model)
        self.tendons = list(tendons)
        if len(self.tendons) != self.n:
            raise ValueError(f'{len(self.tendons)} tendons for {self.n} actuators')
        # Compiled here, not in open(): a bad model or tendon name fails the factory with
        # its own message, before anything is built.
        self._model = load_model(self.model_path, self.tendons, strip_actuators)
        if strip_actuators and node is not None:
            own = model_actuators(mujoco.MjSpec.from_file(self.model_path))
            if own:
                node.get_logger().warning(
                    f"sim.strip_actuators: dropped {self.model_path}'s own actuators "
                    f"{', '.join(own)}")
        self.twin: Optional[RobotTwin] = None
        # Refused here, before anything is built: no display for the viewer, a video file
        # without ffmpeg.
        if viewer:
            check_display()
        if record_video:
            writer_kind(record_video)
        self._want_viewer, self._video_path = viewer, record_video
        self._viewer: Optional[Viewer] = None
        self._video: Optional[VideoRecorder] = None
        self._video_every = max(1, int(round(1.0 / (dt * video_rate))))
        self._viewer_every = max(1, int(round(1.0 / (dt * 60.0))))
        self._node = node
        self._topic = joint_states_topic
        self._every = max(1, int(round(1.0 / (dt * joint_state_rate))))
        self._cycles = 0
        self._pub = None
        self._msg = None
        self._joints: Optional[tuple] = None   # (stamp ns, positions, velocities), newest
        self._wake = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._running = False

    def _make_plant(self):
        self.twin = RobotTwin(self._model, self.tendons, dt=self.dt, params=self.params,
                              seed=self.seed, slack=self.slack)
        return self.twin.plant

    def open(self) -> None:
        super().open()  # the twin's plant, and the boards' law over it
        self._cycles = 0
        if self._want_viewer:
            self._viewer = Viewer(self.twin.model, self.twin.data)
        if self._video_path:
            self._video = VideoRecorder(self.twin.model, self._video_path,
                                        1.0 / (self._video_every * self.dt))
        if self._node is not None and self._topic:
            self._msg = JointState(name=self.twin.joint_names)
            self._pub = self._node.create_publisher(JointState, self._topic, STATE_QOS)
            # Published from a thread of its own, never from the control loop's.
            self._running = True
            self._thread = threading.Thread(target=self._publish_run, name='joint_states',
                                            daemon=True)
            self._thread.start()

    def close(self) -> None:
        if self._thread is not None:
            self._running = False
            self._wake.set()
            self._thread.join()
            self._thread = None
        if self._pub is not None:
            self._node.destroy_publisher(self._pub)
            self._pub = None
        super().close()  # the motors' last period at duty 0
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        if self._video is not None:
            said = self._video.close()
            self._video = None
            if self._node is not None:
                self._node.get_logger().info(said)
        self.twin = None

    def _drive(self, duty: np.ndarray) -> None:
        twin = self.twin
        twin.step(duty)
        self._cycles += 1
        if self._pub is not None and self._cycles % self._every == 0:
            # Stamped on the loop's clock, as the actuators' states are.
            loop = getattr(self._node, 'loop', None)
            if loop is not None:
                self._joints = (loop.stamp_ns, twin.joint_positions, twin.joint_velocities,
                                twin.joint_efforts)
                self._wake.set()
        if self._video is not None and self._cycles % self._video_every == 0:
            self._video.add(twin.data.qpos)
        if self._viewer is not None and self._cycles % self._viewer_every == 0:
            self._viewer.sync()

    def _publish_run(self) -> None:
        while self._running:
            self._wake.wait(0.1)
            self._wake.clear()
            joints, self._joints = self._joints, None
            if joints is None or not self._running:
                continue
            stamp_ns, pos, vel, effort = joints
            msg = self._msg
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            msg.position = pos.tolist()
            msg.velocity = vel.tolist()
            msg.effort = effort.tolist()
            try:
                self._pub.publish(msg)
            except _rclpy.RCLError:
                if self._node.context.ok():
                    raise
                return

    def diagnostics(self) -> List[Dict[str, str]]:
        out = super().diagnostics()
        if self.twin is not None:
            length = self.twin.path_length
            for i, d in enumerate(out):
                d['sim tendon'] = self.tendons[i]
                d['sim path length (m)'] = f'{length[i]:.6f}'
        return out
