"""The sim backend: the plant model behind the driver's own node.

`SimBackend` steps every actuator's plant together, as arrays, by one control period on
each `write()` or `write_commands()`. It behaves as a board-mode actuator: given tension
setpoints it runs the boards' own law (`runtime.board_law.BoardLaw`: the core controller
and observer) inside the backend at the control rate, as the emulated CAN boards do.
The node, the control loop and every interface are the driver's: only this seam differs,
so a robot switches between bench and simulation by the executable it launches, with the
same YAML file.
"""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import yaml

from tendon_actuator_driver.core.errors import ConfigurationError
from tendon_actuator_driver.runtime.backend import Backend, SensorSample
from tendon_actuator_driver.runtime.board_law import BoardLaw
from tendon_actuator_driver.runtime.loop_types import adaptation_report
from tendon_actuator_driver.core.plant import Plant, PlantParams
from tendon_actuator_driver.runtime.params import ParamSpec

from .realtime import RealTimeMeter


#: The plant's sensor-noise parameters, zeroed by `sim.noise: false`.
NOISE_FIELDS = ('load_cell_noise', 'load_cell_offset_sigma', 'hall_noise', 'current_noise')


class SimBackend(Backend):
    """Simulated actuators: the plant model, with the bench's sensor departures."""

    simulated = True
    board_control = True

    def __init__(self, names: Sequence[str], dt: float,
                 params: Optional[Sequence[PlantParams]] = None,
                 slack: Optional[Sequence[float]] = None, seed: Optional[int] = None,
                 real_time_factor: float = 1.0, publish_clock: bool = False,
                 clock_rate: float = 1000.0) -> None:
        super().__init__(list(names))
        self.dt = dt
        self.params = list(params) if params is not None else [PlantParams()] * self.n
        self.slack = None if slack is None else np.asarray(slack, dtype=float)
        self.seed = seed
        self.real_time_factor = real_time_factor
        self.publish_clock = publish_clock
        self.clock_rate = clock_rate
        self.plant: Optional[Plant] = None
        self._valid = np.ones(self.n, dtype=bool)
        self.law = BoardLaw(self.n)
        """What the boards would run in board mode; settings come by configure_actuator."""
        self._law_lock = threading.Lock()
        """A board takes a CONFIG between two loop steps, never during one: settings
        arrive on the node's parameter thread while the loop thread steps the law."""
        self._settings: List[Dict[str, float]] = [{} for _ in range(self.n)]
        self._out = np.zeros(self.n)
        self._boards = False
        self._all = np.ones(self.n, dtype=bool)
        self.meter = RealTimeMeter()
        """Simulated seconds per wall second over the last second (diagnostics)."""

    def real_time(self) -> Optional[float]:
        """The achieved real-time factor over the last second; None until measured."""
        return self.meter.factor()

    def open(self) -> None:
        self.plant = self._make_plant()
        law = BoardLaw(self.n)
        with self._law_lock:
            for i, s in enumerate(self._settings):
                law.configure(i, s)
            self.law = law

    def configure_actuator(self, index: int, settings: Dict[str, float]) -> None:
        known = {k: float(v) for k, v in settings.items()}
        with self._law_lock:
            self._settings[index].update(known)
            self.law.configure(index, known)
        self._boards = self._boards or 'kp' in known  # the loop's board settings

    def close(self) -> None:
        if self.plant is not None:
            self._drive(np.zeros(self.n))
        self.plant = None

    def _make_plant(self) -> Plant:
        """The actuators' plant (a subclass may couple it to a robot model)."""
        return Plant(self.n, self.params, dt=self.dt, seed=self.seed, slack=self.slack)

    def _drive(self, duty: np.ndarray) -> None:
        """Advance the plant one control period with the motors at `duty`."""
        self.plant.step(duty)

    def read(self) -> SensorSample:
        s = self.plant.sensors()
        law = self.law
        # The board's loop step, on what the sensors read now and the last command it
        # got (a board applies a setpoint at its next step); its duty drives the coming
        # period, and its terms go with this reading.
        one = self._all
        with self._law_lock:
            if self._boards:  # only when a board closes a loop (host mode: plain duty)
                self._out = law.step(s.load_cell_v, s.hall_angle, np.isfinite(s.hall_angle),
                                     one, one, self.plant.t, self.dt)
            c = law.controller
            board = law.tension_mode
            terms = {'p': c.p_term, 'i': c.i_term + c.transfer, 'd': c.d_term,
                     'damping': c.damping_term, 'ff': c.ff_term, **adaptation_report(c)}
            # Copies (a parameter change alters the controller's arrays in place), and
            # np.where only where some actuators are boards and some not.
            boards = np.count_nonzero(board)
            if boards == self.n:
                terms = {k: v.copy() for k, v in terms.items()}
            elif boards == 0:
                terms = {k: np.zeros(self.n, v.dtype) for k, v in terms.items()}
            else:
                terms = {k: np.where(board, v, 0).astype(v.dtype) for k, v in terms.items()}
            counting = law.observer.initialised & self._boards
            multi_turn = law.multi_turn_angle if np.count_nonzero(counting) == self.n \
                else np.where(counting, law.multi_turn_angle, np.nan)
        return SensorSample(stamp=self.plant.t, load_cell_v=s.load_cell_v,
                            hall_angle=s.hall_angle, motor_current=s.motor_current,
                            valid=self._valid, multi_turn_angle=multi_turn,
                            control_terms=terms)

    def write(self, duty: np.ndarray, enable: np.ndarray) -> None:
        self.write_commands(np.zeros(self.n), duty, np.ones(self.n, dtype=bool), enable)

    def write_commands(self, tension: np.ndarray, duty: np.ndarray, duty_mode: np.ndarray,
                       enable: np.ndarray) -> None:
        # Duty goes to the motor at once (host mode, procedures), as a board drives it; a
        # tension setpoint reaches the board's loop at its next step (read()).
        law = self.law
        self.meter.tick(self.plant.t)
        with self._law_lock:
            law.command_all(tension, duty, duty_mode, enable, self.plant.t)
            lim = law.duty_limit.copy()
        if not np.count_nonzero(duty_mode):  # all setpoints: the boards' duty drives
            self._drive(self._out)
            return
        # np.minimum/np.maximum: np.clip, at a quarter of its cost.
        direct = np.where(enable, np.minimum(np.maximum(duty, -lim), lim), 0.0)
        self._drive(np.where(duty_mode, direct, self._out))

    def diagnostics(self) -> List[Dict[str, str]]:
        if self.plant is None:
            return super().diagnostics()
        p = self.plant
        rtf = self.meter.factor()
        rtf = 'not measured yet' if rtf is None else f'{rtf:.3f}'
        out = [{'sim true tension (N)': f'{p.tension[i]:.3f}',
                'sim true tendon length (m)': f'{p.tendon_length[i]:.6f}',
                'sim real-time factor, last 1 s': rtf}
               for i in range(self.n)]
        return out


#: The sim's own node-wide parameters, all read-only.
SIM_PARAMETERS = (
    ParamSpec('sim.real_time_factor', 1.0,
              'simulated seconds per wall-clock second; 0 runs as fast as possible',
              0.0, 1000.0),
    ParamSpec('sim.publish_clock', False,
              'publish the simulated time on /clock (for nodes with use_sim_time)'),
    ParamSpec('sim.clock_rate', 1000.0, '/clock publication rate in simulated time (Hz)',
              1.0, 10000.0),
    ParamSpec('sim.seed', -1,
              'seed of the sensor noise and pre-tension draws; -1: a fresh one each run'),
    ParamSpec('sim.noise', True, 'simulate sensor noise (false: noiseless sensors)'),
    ParamSpec('sim.model', '',
              "the robot: a shipped model's name (elbow, wrist, hand16) or an MJCF file; "
              "each actuator pulls the model's tendon <a>.sim.tendon. '': the bench's "
              'fixed springs'),
    ParamSpec('sim.joint_states_topic', 'joint_states',
              "with sim.model: the robot's joints (sensor_msgs/JointState); '': none"),
    ParamSpec('sim.joint_state_rate', 100.0,
              'with sim.model: joint state rate in simulated time (Hz)', 1.0, 1000.0),
    ParamSpec('sim.viewer', False,
              "with sim.model: open MuJoCo's passive viewer on the robot (needs a display)"),
    ParamSpec('sim.record_video', '',
              'with sim.model: render the robot offscreen to this file (.gif; .mp4 with '
              "ffmpeg; else a directory of PNG frames); '': none"),
    ParamSpec('sim.video_rate', 10.0,
              'with sim.record_video: frames per simulated second', 1.0, 60.0),
    ParamSpec('sim.strip_actuators', False,
              "with sim.model: drop the model's own actuators (false: a model that has "
              'any is refused, naming them)'),
)

#: The sim's per-actuator parameters, declared as ``<actuator>.<name>``, all read-only.
SIM_ACTUATOR_PARAMETERS = (
    ParamSpec('sim.slack', -1.0, 'tendon slack at start (m); -1: drawn as on the bench',
              -1.0, 0.1),
    ParamSpec('sim.spring_stiffness', PlantParams().spring_stiffness,
              'stiffness of the simulated load (N/m): the bench spring; with sim.model, '
              'a spring in series with the tendon', 100.0, 1.0e7),
    ParamSpec('sim.plant_file', '',
              "a plant parameter YAML (`identify BAG --out FILE`): its params replace the "
              "plant's defaults, its slack is the start's unless sim.slack is given; '': "
              'the defaults'),
    ParamSpec('sim.tendon', '',
              "with sim.model: the model's tendon this actuator pulls; '': the actuator's "
              'name'),
)


#: The top-level key of a plant file (as tendon_actuator_driver.lab.identify writes it).
PLANT_FILE_KEY = 'tendon_actuator_plant'


def load_plant_file(path: str, base: PlantParams) -> Tuple[PlantParams, Optional[float]]:
    """`base` with a plant file's params, and the file's slack (m; None if it has none).

    Raises ConfigurationError, naming the file, when it cannot be read, is not a plant
    file, names a field PlantParams does not have, or gives a value it refuses.
    """
    try:
        doc: Any = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise ConfigurationError(f'sim.plant_file {path}: cannot be read ({e})') from None
    body = doc.get(PLANT_FILE_KEY) if isinstance(doc, dict) else None
    if not isinstance(body, dict) or not isinstance(body.get('params', {}), dict):
        raise ConfigurationError(f'sim.plant_file {path}: not a plant file (no '
                                 f'{PLANT_FILE_KEY}.params mapping)')
    values = body.get('params', {})
    known = {f.name for f in dataclasses.fields(PlantParams)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigurationError(f'sim.plant_file {path}: unknown plant parameter(s) '
                                 f'{", ".join(unknown)}')
    try:
        params = dataclasses.replace(base, **{k: float(v) for k, v in values.items()})
        Plant(1, params)  # validates every field
        slack = body.get('slack')
        slack = None if slack is None else float(slack)
    except (TypeError, ValueError) as e:
        raise ConfigurationError(f'sim.plant_file {path}: {e}') from None
    return params, slack


class SimBackendFactory:
    """Declares the sim's own parameters and builds a SimBackend from them."""

    kind = 'sim'

    def declare_parameters(self, node, names: List[str]) -> None:
        from tendon_actuator_driver.runtime.node import parameter_descriptor as _descriptor
        for prefix, specs in [('', SIM_PARAMETERS)] + [(f'{n}.', SIM_ACTUATOR_PARAMETERS)
                                                       for n in names]:
            for spec in specs:
                node.declare_parameter(prefix + spec.name, spec.default, _descriptor(
                    spec.description, spec.low, spec.high, read_only=True))

    @staticmethod
    def parameter_names(names: List[str]) -> List[str]:
        """Every parameter this factory declares for actuators `names`."""
        return [s.name for s in SIM_PARAMETERS] + [
            f'{n}.{s.name}' for n in names for s in SIM_ACTUATOR_PARAMETERS]

    @staticmethod
    def topics(node) -> List[tuple]:
        """(what, topic) of the twin's own topic: its joints, with sim.model only."""
        topic = node.get_parameter('sim.joint_states_topic').value
        on = node.get_parameter('sim.model').value and topic
        return [("parameter 'sim.joint_states_topic'", topic)] if on else []

    @staticmethod
    def foreign_parameters(names: List[str],
                           given: Optional[Dict[str, Any]] = None) -> List[str]:
        """The driver's parameters, by name: one YAML file drives both, so the sim ignores them.

        `given`: the node's parameter overrides (name -> value). Their ``can.buses`` names
        the driver's buses, whose ``can.<bus>.<key>`` are then the driver's too; any other
        ``can.*`` key is refused here as the driver refuses it (``can.status_timout``).
        A ``can.buses`` the driver would refuse is refused here with its reason.
        """
        from tendon_actuator_driver.canbus.parameters import BUSES_PARAMETER, check_bus_names
        from tendon_actuator_driver.main import CanBackendFactory
        buses = (given or {}).get(BUSES_PARAMETER) or []
        if isinstance(buses, str) or not isinstance(buses, (list, tuple)):
            raise ConfigurationError(f"parameter '{BUSES_PARAMETER}' = {buses!r} refused: "
                                     "must be a list of bus names, e.g. [arm, hand]")
        return CanBackendFactory.parameter_names(names, check_bus_names(list(buses)))

    def create(self, node, names: List[str]) -> SimBackend:
        get = lambda key: node.get_parameter(key).value  # noqa: E731
        params, file_slack = [], []
        for n in names:
            p = dataclasses.replace(PlantParams(),
                                    spring_stiffness=get(f'{n}.sim.spring_stiffness'))
            fitted = None
            if get(f'{n}.sim.plant_file'):
                p, fitted = load_plant_file(get(f'{n}.sim.plant_file'), p)
            if not get('sim.noise'):
                p = dataclasses.replace(p, **{f: 0.0 for f in NOISE_FIELDS})
            params.append(p)
            file_slack.append(fitted)
        seed = get('sim.seed')
        seed = None if seed < 0 else seed
        # A negative slack parameter means 'as on the bench': the plant file's, or drawn
        # from the plant's range.
        rng = np.random.default_rng(seed)
        slack = [s if s >= 0 else f if f is not None else rng.uniform(p.slack_min, p.slack_max)
                 for s, f, p in zip((get(f'{n}.sim.slack') for n in names), file_slack,
                                    params)]
        if get('sim.model'):
            # The robot twin (MuJoCo): imported only when asked for.
            try:
                from .robot_backend import RobotSimBackend
            except ImportError as e:
                raise ConfigurationError(f'sim.model needs the mujoco package ({e})') from None
            backend = RobotSimBackend(
                names, dt=1.0 / get('control_rate'), model=get('sim.model'),
                tendons=[get(f'{n}.sim.tendon') or n for n in names], params=params,
                slack=slack, seed=seed, real_time_factor=get('sim.real_time_factor'),
                publish_clock=get('sim.publish_clock'), clock_rate=get('sim.clock_rate'),
                node=node, joint_states_topic=get('sim.joint_states_topic'),
                joint_state_rate=get('sim.joint_state_rate'),
                strip_actuators=get('sim.strip_actuators'), viewer=get('sim.viewer'),
                record_video=get('sim.record_video'), video_rate=get('sim.video_rate'))
            pulls = ', '.join(f'{n} pulls {t}' for n, t in zip(names, backend.tendons))
            node.get_logger().info(f"sim.model '{get('sim.model')}': {backend.model_path}; "
                                   f'tendons: {pulls}')
            return backend
        node.get_logger().info("sim.model '': the bench (one spool and spring per actuator)")
        return SimBackend(
            names, dt=1.0 / get('control_rate'), params=params, slack=slack, seed=seed,
            real_time_factor=get('sim.real_time_factor'),
            publish_clock=get('sim.publish_clock'), clock_rate=get('sim.clock_rate'))
