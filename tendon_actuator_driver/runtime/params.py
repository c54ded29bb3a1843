"""Per-actuator parameters: names, defaults, units, ranges and checks, in one table.

The node declares these for every actuator as `<actuator>.<name>`, with descriptors built
from this table, so `ros2 param describe` tells users the unit and range of each, and both
the sim and the driver present exactly the same parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Dict, Optional, Tuple, Union

from .control_loop import HARDWARE_MAX_TENSION, TIMEOUT_ACTIONS, ActuatorSettings
from .loop_types import CONTROL_LOCATIONS, SETPOINT_ACTIONS
from ..core.controller import TUNED
from ..core.plant import PlantParams

Value = Union[bool, int, float, str]

_NOMINAL = PlantParams()


@dataclass(frozen=True)
class ParamSpec:
    """One parameter a node declares: name, typed default, description, range."""

    name: str
    default: Value
    description: str
    low: Optional[float] = None
    high: Optional[float] = None


def _spec(name: str, default: Value, description: str,
          bounds: Optional[Tuple[float, float]] = None) -> ParamSpec:
    low, high = bounds if bounds is not None else (None, None)
    return ParamSpec(name, default, description, low, high)


# Gains act on tension in N and produce duty as a fraction of full scale.
ACTUATOR_PARAMS = (
    _spec('kp', TUNED.kp, 'proportional gain (duty per N)', (0.0, 1.0)),
    _spec('ki', TUNED.ki, 'integral gain (duty per N*s)', (0.0, 100.0)),
    _spec('kd', TUNED.kd, 'derivative gain (duty*s per N)', (0.0, 1.0)),
    _spec('kff', TUNED.kff, 'feedforward coefficient (duty per N of setpoint)', (0.0, 0.1)),
    _spec('kv', TUNED.kv, 'velocity damping on tendon velocity (duty per m/s)', (0.0, 1000.0)),
    _spec('d_filter', TUNED.d_filter, 'derivative filter time constant (s)', (0.0, 1.0)),
    _spec('i_limit', TUNED.i_limit, 'largest integral contribution (duty)', (0.0, 1.0)),
    _spec('i_band', TUNED.i_band,
          'integral separation: the integral rate falls off for errors beyond this (N)',
          (0.1, 1.0e6)),
    _spec('adapt_ff', bool(TUNED.adapt_ff),
          'adapt the feedforward online while tension-controlled and taut (kff is then the '
          'calibrated value it starts from; doc/science.md)'),
    _spec('adapt_range', TUNED.adapt_range,
          'the adapted feedforward stays within kff * (1 +- adapt_range) (fraction)',
          (0.0, 0.9)),
    _spec('adapt_rate', TUNED.adapt_rate,
          'largest rate of change of the adapted feedforward (fraction of kff per s)',
          (0.0, 10.0)),
    _spec('max_tension', 300.0, 'largest tension setpoint accepted (N)',
          (0.0, HARDWARE_MAX_TENSION)),
    _spec('tension_fault_margin', 20.0,
          'measured tension above max_tension + margin latches a fault (N)', (0.0, 50.0)),
    _spec('max_duty', 0.9, 'largest duty magnitude sent to the motor (fraction)', (0.0, 1.0)),
    _spec('max_setpoint_rate', 5000.0, 'setpoint rate limit (N/s)', (1.0, 1.0e6)),
    _spec('spool_radius', _NOMINAL.spool_radius, 'spool radius at zero angle (m)',
          (0.001, 0.05)),
    _spec('ks_slope', 0.0, 'radius correction Ks = 1 + ks_slope * angle (1/rad)',
          (-0.01, 0.01)),
    _spec('initial_length', 0.0, 'tendon length at the first reading (m)', (-10.0, 10.0)),
    _spec('load_cell_gain', _NOMINAL.load_cell_gain, 'load-cell gain (N per V)',
          (1.0, 10000.0)),
    _spec('load_cell_offset', _NOMINAL.load_cell_offset,
          'load-cell amplifier output at zero tension (V)', (-1.0, 5.0)),
    _spec('command_timeout', 0.0,
          'tension command watchdog (s); 0 disables it', (0.0, 60.0)),
    _spec('timeout_action', 'hold',
          "on watchdog: 'hold' the setpoint, ramp to 'zero' N, or 'disable' the motor"),
    _spec('state_rate', 100.0, 'state publication rate (Hz)', (0.1, 1000.0)),
    _spec('pretension_tension', 5.0, 'tension at which slack counts as taken up (N)',
          (0.5, 50.0)),
    _spec('pretension_speed', 0.005, 'tendon speed while reeling in slack (m/s)',
          (0.0005, 0.05)),
    _spec('pretension_timeout', 10.0, 'give up taking up slack after this long (s)',
          (0.1, 120.0)),
    _spec('pretension_on_enable', False,
          'take up slack (and set the length reference) on every enable'),
    _spec('command_max_age', 0.5,
          'a tension command sent longer ago than this is refused as stale (s); 0: any age',
          (0.0, 60.0)),
    _spec('tare_max_correction', 10.0,
          'largest change of the zero that tare accepts (N); raise it to override',
          (0.0, HARDWARE_MAX_TENSION)),
    _spec('control_location', 'board',
          "where the tension loop runs: 'board' (the actuator's board, setpoints streamed) "
          "or 'host' (this node's loop, duty streamed); changing it disables the actuator"),
    _spec('board_setpoint_hold', 0.5,
          'board mode: the board holds the last setpoint this long when setpoints stop, '
          'then does board_setpoint_action (s)', (0.0, 60.0)),
    _spec('board_setpoint_action', 'ramp',
          "board mode, after the hold: 'ramp' the tension to 0 N at board_setpoint_ramp, "
          "then cut, or 'cut' the motor at once"),
    _spec('board_setpoint_ramp', 100.0,
          'board mode: rate of the ramp to 0 N when setpoints stop (N/s)', (1.0, 1.0e5)),
)

SPECS: Dict[str, ParamSpec] = {s.name: s for s in ACTUATOR_PARAMS}
GAIN_NAMES = ('kp', 'ki', 'kd', 'kff', 'kv', 'd_filter', 'i_limit', 'i_band', 'adapt_ff',
              'adapt_range', 'adapt_rate')


def check_value(name: str, value: Value) -> Optional[str]:
    """Return why `value` is not acceptable for parameter `name`, or None."""
    spec = SPECS[name]
    if isinstance(spec.default, bool):
        return None if isinstance(value, bool) else f'{name} must be true or false'
    if isinstance(spec.default, str):
        if not isinstance(value, str):
            return f'{name} must be a string'
        if name == 'timeout_action' and value not in TIMEOUT_ACTIONS:
            return f"{name} must be one of {', '.join(TIMEOUT_ACTIONS)}, got '{value}'"
        if name == 'board_setpoint_action' and value not in SETPOINT_ACTIONS:
            return f"{name} must be one of {', '.join(SETPOINT_ACTIONS)}, got '{value}'"
        if name == 'control_location' and value not in CONTROL_LOCATIONS:
            return f"{name} must be one of {', '.join(CONTROL_LOCATIONS)}, got '{value}'"
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f'{name} must be a number, got {type(value).__name__}'
    if not math.isfinite(value):
        return f'{name} must be finite, got {value}'
    if spec.low is not None and value < spec.low:
        return f'{name} = {value} is below its minimum {spec.low}'
    if spec.high is not None and value > spec.high:
        return f'{name} = {value} is above its maximum {spec.high}'
    return None


def settings_from(values: Dict[str, Value], base: Optional[ActuatorSettings] = None
                  ) -> ActuatorSettings:
    """Build ActuatorSettings from parameter values (missing ones keep `base`'s)."""
    base = base or ActuatorSettings()
    gains = {k: float(values[k]) for k in GAIN_NAMES if k in values}
    others = {k: (v if isinstance(v, (str, bool)) else float(v))
              for k, v in values.items() if k not in GAIN_NAMES and k in SPECS}
    return replace(base, gains=replace(base.gains, **gains), **others)


def default_settings() -> ActuatorSettings:
    """The settings of an actuator configured with every default."""
    return settings_from({s.name: s.default for s in ACTUATOR_PARAMS})
