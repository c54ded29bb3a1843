"""The robot twin: our actuator plants pulling the tendons of a MuJoCo model of the robot.

The plant (`core/plant.py`) keeps everything on the actuator's side of the tendon: motor,
current-mode drive, gearbox, spool, friction, slack, the tendon's elasticity and creep,
and the sensors. The MuJoCo model supplies the far end: each actuator's tendon is one of
the model's tendons (spatial, routed over sites and wrapping geometry, or fixed), whose
path length and velocity follow from the robot's joints. Each step:

1. the plant advances one step against the path's change of length and its rate
   (`Plant(..., far_end=True)`), which gives the tendon's tension;
2. the tension pulls on the model's tendon: an actuator added to the model per driven
   tendon, with tendon transmission and gain -1, so its force is `-tension` along the
   tendon (shortening it) and MuJoCo spreads it over the joints by the tendon's moment
   arms;
3. the model advances one step, and its new path lengths and velocities feed the next.

Both advance together at `dt / substeps`, where `substeps` is the smallest count that
makes the step no longer than the model's own `timestep`: a control period of 1 ms on a
model with a 0.5 ms timestep takes two plant steps and two MuJoCo steps per `step()`.
This module uses MuJoCo and numpy only (no rclpy): the ROS side is `robot_backend.py`.
"""

from __future__ import annotations

import math
import os
from typing import List, Optional, Sequence, Union

import mujoco
import numpy as np

from tendon_actuator_driver.core.errors import ConfigurationError
from tendon_actuator_driver.core.plant import Plant, PlantParams

#: The models shipped with the package, by name (`sim.model: elbow`).
MODELS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'models')

#: Prefix of the actuators this module adds to a model, one per driven tendon.
PULL_PREFIX = 'tendon_actuator_pull_'


def _as_slice(ids: np.ndarray) -> Union[slice, np.ndarray]:
    """`ids` as a slice when they are consecutive and ascending, else as they are."""
    if len(ids) and (np.diff(ids) == 1).all():
        return slice(int(ids[0]), int(ids[-1]) + 1)
    return ids


class RobotModelError(ConfigurationError):
    """A model that cannot be loaded, or that lacks a tendon an actuator names."""


def model_path(name_or_path: str) -> str:
    """Return the MJCF file for `name_or_path`: a shipped model's name, or a file path."""
    if os.sep not in name_or_path and not name_or_path.endswith('.xml'):
        path = os.path.join(MODELS_DIR, name_or_path + '.xml')
        if not os.path.isfile(path):
            shipped = sorted(f[:-4] for f in os.listdir(MODELS_DIR) if f.endswith('.xml'))
            raise RobotModelError(f'no shipped model {name_or_path!r} (shipped: '
                                  f"{', '.join(shipped)}; or give a path to an MJCF file)")
        return path
    if not os.path.isfile(name_or_path):
        raise RobotModelError(f'model file {name_or_path!r} not found')
    return name_or_path


def model_actuators(spec: mujoco.MjSpec) -> List[str]:
    """The actuators an MJCF model has of its own, by name (unnamed: `#index (joint)`)."""
    return [a.name or f'#{i} (on {a.target or "?"})' for i, a in enumerate(spec.actuators)]


def load_model(path: str, tendons: Sequence[str],
               strip_actuators: bool = False) -> mujoco.MjModel:
    """Compile the MJCF file at `path`, with one pulling actuator per tendon in `tendons`.

    A model that has actuators of its own is refused, naming them: they would act on the
    robot beside the tendons (a `<position>` servo holds its joint wherever the tendons
    pull). `strip_actuators` removes them instead (`sim.strip_actuators`).
    """
    try:
        spec = mujoco.MjSpec.from_file(path)
    except ValueError as e:  # mujoco reports XML and schema errors as ValueError
        raise RobotModelError(f'cannot load {path}: {e}') from None
    own = model_actuators(spec)
    if own and not strip_actuators:
        raise RobotModelError(
            f"{path} has actuators of its own ({', '.join(own)}): they would move the "
            'robot beside the tendons; remove them from the file, or set '
            'sim.strip_actuators: true to drop them')
    for act in list(spec.actuators):
        spec.delete(act)
    names = {t.name for t in spec.tendons}
    missing = [t for t in tendons if t not in names]
    if missing:
        raise RobotModelError(f"{path} has no tendon {', '.join(map(repr, missing))} "
                              f"(its tendons: {', '.join(sorted(names)) or 'none'})")
    if len(set(tendons)) != len(tendons):
        raise RobotModelError(f'two actuators drive the same tendon: {list(tendons)}')
    for tendon in tendons:
        act = spec.add_actuator()
        act.name = PULL_PREFIX + tendon
        act.trntype = mujoco.mjtTrn.mjTRN_TENDON
        act.target = tendon
        act.gainprm[0] = -1.0   # force = -ctrl: ctrl is the tension, pulling the tendon in
        act.ctrllimited = 0     # the plant bounds the tension; the model must not clip it
        act.forcelimited = 0
    try:
        return spec.compile()
    except ValueError as e:
        raise RobotModelError(f'cannot compile {path}: {e}') from None


class RobotTwin:
    """`n` actuator plants pulling `n` tendons of a MuJoCo model, stepped together.

    `tendons[j]` is the model tendon actuator j drives; `params`, `seed` and `slack` are
    the plant's (`slack`: the tendon's slack at the start, m, negative for a pre-stretch).
    The model starts at rest from `qpos` (the model's nq positions) when given, else from
    its first keyframe when it has one, else from its reference configuration; path
    lengths are measured from there.
    """

    def __init__(self, model: Union[str, mujoco.MjModel], tendons: Sequence[str],
                 dt: float = 1e-3,
                 params: Union[PlantParams, Sequence[PlantParams]] = PlantParams(),
                 seed: Optional[int] = None,
                 slack: Union[np.ndarray, float, None] = None,
                 qpos: Optional[np.ndarray] = None) -> None:
        if not dt > 0.0:
            raise ValueError(f'dt must be positive, got {dt}')
        self.tendons = list(tendons)
        if not self.tendons:
            raise ValueError('a robot twin needs at least one tendon')
        self.model = model if isinstance(model, mujoco.MjModel) else load_model(
            model_path(model), self.tendons)
        m = self.model
        self._ten = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, t)
                              for t in self.tendons])
        self._act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR,
                                                PULL_PREFIX + t) for t in self.tendons])
        if (self._ten < 0).any() or (self._act < 0).any():
            raise RobotModelError('the model lacks a tendon or its pulling actuator; '
                                  'load it with load_model()')
        self.dt = float(dt)
        self.substeps = max(1, math.ceil(self.dt / m.opt.timestep - 1e-9))
        m.opt.timestep = self.dt / self.substeps
        self.data = mujoco.MjData(m)
        if m.nkey > 0:
            mujoco.mj_resetDataKeyframe(m, self.data, 0)
            self.data.qvel[:] = 0.0
        if qpos is not None:
            self.data.qpos[:] = qpos
        mujoco.mj_forward(m, self.data)   # includes mj_step1's kinematics
        self.path_length0 = self.data.ten_length[self._ten].copy()
        # What step() reads and writes, looked up once: mjData's arrays are fixed for its
        # lifetime, and tendons and actuators that are consecutive ids (the usual case:
        # the pulling actuators are appended in order) are read as a slice, a view.
        self._ten_length, self._ten_velocity = self.data.ten_length, self.data.ten_velocity
        self._ctrl = self.data.ctrl
        self._ten_at = _as_slice(self._ten)
        self._act_at = _as_slice(self._act)
        self.plant = Plant(len(self.tendons), params, dt=self.dt / self.substeps, seed=seed,
                           slack=slack, far_end=True)
        # The robot's 1-dof joints (hinge, slide), for joint states.
        kinds = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
        joints = [j for j in range(m.njnt) if int(m.jnt_type[j]) in map(int, kinds)]
        self.joint_names: List[str] = [
            mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f'joint{j}' for j in joints]
        self._qadr = m.jnt_qposadr[joints].astype(np.intp)
        self._vadr = m.jnt_dofadr[joints].astype(np.intp)

    @property
    def n(self) -> int:
        """Number of actuators (driven tendons)."""
        return len(self.tendons)

    @property
    def t(self) -> float:
        """Seconds of simulated time since the start."""
        return self.plant.t

    def step(self, duty: np.ndarray) -> None:
        """Hold `duty` (signed fraction per actuator) for one `dt`: plant and model together."""
        m, d, plant = self.model, self.data, self.plant
        ten, length0, ctrl, act = self._ten_at, self.path_length0, self._ctrl, self._act_at
        for _ in range(self.substeps):
            # mj_step split in two: step1 (kinematics, tendon lengths and velocities) was
            # done at the end of the previous step, so the plant sees the path as it is
            # now; step2 applies the tension and integrates. (The plant copies what it is
            # given, so the velocity may be a view.)
            plant.step(duty, self._ten_length[ten] - length0, self._ten_velocity[ten])
            ctrl[act] = plant.tension
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)

    # ------------------------------------------------------------------ the robot's state
    @property
    def path_length(self) -> np.ndarray:
        """Each driven tendon's path length in the model (m)."""
        return self.data.ten_length[self._ten].copy()

    @property
    def path_velocity(self) -> np.ndarray:
        """Each driven tendon's rate of lengthening in the model (m/s)."""
        return self.data.ten_velocity[self._ten].copy()

    @property
    def joint_positions(self) -> np.ndarray:
        """The robot's 1-dof joint positions (rad or m), in `joint_names` order."""
        return self.data.qpos[self._qadr].copy()

    @property
    def joint_velocities(self) -> np.ndarray:
        """The robot's 1-dof joint velocities (rad/s or m/s), in `joint_names` order."""
        return self.data.qvel[self._vadr].copy()

    @property
    def joint_efforts(self) -> np.ndarray:
        """What the tendons' tensions apply to each 1-dof joint (N m or N), as `joint_names`.

        MuJoCo's `qfrc_actuator`: each pulling actuator's force through its tendon's moment
        arms, over the last step; the model's passive forces (joint damping, springs,
        limits) and gravity are not in it.
        """
        return self.data.qfrc_actuator[self._vadr].copy()

    def moment_arms(self) -> np.ndarray:
        """Each driven tendon's moment arms at the present pose: -dL/dq (n x nv; m, or -)."""
        m = self.model
        jac = np.zeros((m.ntendon, m.nv))
        if hasattr(m, 'ten_J_rownnz'):   # MuJoCo 3.3 on: ten_J is stored sparse
            mujoco.mju_sparse2dense(jac, self.data.ten_J, m.ten_J_rownnz, m.ten_J_rowadr,
                                    m.ten_J_colind)
        else:
            jac[:] = np.asarray(self.data.ten_J).reshape(m.ntendon, m.nv)
        return -jac[self._ten]

    def joint_torque(self) -> np.ndarray:
        """Generalised force the tendons apply to the joints now (N m or N, length nv)."""
        return self.data.qfrc_actuator.copy()
