"""The seam between the control loop and whatever moves the tendons.

A backend reads every actuator's sensors and writes every actuator's duty, as arrays of
one entry per actuator in configuration order. The hardware backend speaks CAN; the sim
backend steps the plant model. The control loop, the node and every ROS interface sit
above this seam and are the same for both.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np


@dataclass
class SensorSample:
    """One reading of every actuator's sensors (arrays of length n)."""

    stamp: float
    """Time of the reading on the loop clock (s)."""
    load_cell_v: np.ndarray
    """Raw load-cell amplifier output (V); the node applies gain and offset."""
    hall_angle: np.ndarray
    """Single-turn absolute spool angle in [0, 2*pi) (rad)."""
    motor_current: np.ndarray
    """Measured motor current (A)."""
    valid: np.ndarray
    """True where this actuator's reading is fresh and usable."""
    device_faults: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.uint32))
    """Fault bits reported by the device itself (0: none); empty when not reported.
    Bit `COMMS_TIMEOUT_BIT` means the backend lost the device, not a device fault."""
    multi_turn_angle: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The spool angle the device counted itself, turns included (rad), NaN where it has
    none; empty when the backend reports none. Board mode counts turns on the board."""
    reading_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """When each actuator's reading was taken (s, the loop clock); empty: at `stamp`."""
    control_terms: Optional[Dict[str, np.ndarray]] = None
    """The device's own controller terms (duty) by name: p, i, d, damping, ff; None when
    the device does not close the loop or does not report them."""
    turns_lost: Optional[Dict[int, str]] = None
    """Actuator index -> why the turns the device counted can no longer be trusted
    (since the previous reading): the loop unreferences that length with the reason."""


#: Set in `SensorSample.device_faults` by a backend that has lost touch with a device.
COMMS_TIMEOUT_BIT = 1 << 31


class Backend(abc.ABC):
    """Reads sensors and writes duty for a fixed set of actuators.

    Lifecycle: `open()` once before use, then `read()`/`write()` once per control cycle,
    then `close()`. `close()` leaves every motor unpowered and is safe to call twice.
    """

    #: True when the backend owns time (the sim): the loop then advances a simulated
    #: clock by one period per cycle and may run faster or slower than real time.
    simulated: bool = False
    #: True when its devices close the tension loop themselves (board mode): the loop
    #: then calls `write_commands` instead of `write`.
    board_control: bool = False

    def __init__(self, names: List[str]) -> None:
        self.names = list(names)

    @property
    def n(self) -> int:
        """Number of actuators."""
        return len(self.names)

    @abc.abstractmethod
    def open(self) -> None:
        """Acquire the transport (open the bus, build the plant)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Command zero duty, release the transport; idempotent."""

    @abc.abstractmethod
    def read(self) -> SensorSample:
        """Return the latest sensor reading of every actuator, without blocking long."""

    @abc.abstractmethod
    def write(self, duty: np.ndarray, enable: np.ndarray) -> None:
        """Send one duty (signed fraction, already limited) and enable flag per actuator.

        A simulated backend advances its plant by one control period here.
        """

    def write_commands(self, tension: np.ndarray, duty: np.ndarray, duty_mode: np.ndarray,
                       enable: np.ndarray) -> None:
        """Send one command per actuator: a tension setpoint, or a duty.

        Where not `duty_mode`, a tension setpoint (N) that the device follows with its own
        controller; else `duty` as `write` does. Only for backends with `board_control`;
        a simulated one advances one period here.
        """
        raise NotImplementedError(f'{type(self).__name__} does not close the loop itself')

    def configure_actuator(self, index: int, settings: Dict[str, float]) -> None:
        """Pass device-side settings to actuator `index`; default: none.

        Limits and watchdog; in board mode the controller's gains and limits too (SI
        names of ``canbus.protocol.SETTINGS``).
        """

    def clear_faults(self, index: int) -> bool:
        """Ask actuator `index`'s device to clear its own faults; True when it did."""
        return True

    def diagnostics(self) -> List[Dict[str, str]]:
        """Return key/value details per actuator for the diagnostics topic: counters, link."""
        return [{} for _ in self.names]
