"""Joint-space PD by antagonistic tensions: what a robot user's controller does (pure numpy).

A joint driven by a flexor and an extensor tendon of moment arm `r` gets the torque
`r * (T_flexor - T_extensor)`. The PD asks for

    tau = kp * (q_target - q) - kd * qdot + tau_ff

and splits it over the pair with a co-contraction floor: the tendon on the torque's side
pulls `floor + |tau| / r`, the other holds `floor`, so both stay taut (no slack to take up
on a reversal) and the joint's stiffness can be raised with the floor. Every tension is
clipped to `[pretension, max_tension]`: a tendon is never asked to go below its
pretension, and never above what the actuator may pull.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import numpy as np


@dataclass(frozen=True)
class JointPdGains:
    """Gains of the joint-space PD of one antagonistic pair (SI units)."""

    kp: float = 20.0
    """Stiffness (N m/rad)."""
    kd: float = 1.0
    """Damping (N m s/rad)."""
    floor: float = 30.0
    """Co-contraction floor: the smaller of the pair's two tensions (N)."""
    pretension: float = 10.0
    """No tension command goes below this (N)."""
    max_tension: float = 250.0
    """No tension command goes above this (N)."""


def antagonist_tensions(q: np.ndarray, qdot: np.ndarray, q_target: np.ndarray,
                        moment_arm: np.ndarray, gains: JointPdGains,
                        tau_ff: np.ndarray = 0.0) -> Tuple[np.ndarray, np.ndarray]:
    """Return (flexor, extensor) tensions (N) for joints at `q` (rad) moving at `qdot`.

    `moment_arm` (m) is the pair's moment arm per joint; a positive torque is the
    flexor's direction. `tau_ff` (N m) is added to the PD's torque (e.g. gravity).
    """
    if gains.pretension < 0.0 or gains.floor < gains.pretension \
            or gains.max_tension < gains.floor:
        raise ValueError('need 0 <= pretension <= floor <= max_tension, got '
                         f'{gains.pretension}, {gains.floor}, {gains.max_tension}')
    tau = gains.kp * (np.asarray(q_target) - q) - gains.kd * np.asarray(qdot) + tau_ff
    extra = np.abs(tau) / np.asarray(moment_arm)
    flexor = gains.floor + np.where(tau > 0.0, extra, 0.0)
    extensor = gains.floor + np.where(tau < 0.0, extra, 0.0)
    lo, hi = gains.pretension, gains.max_tension
    return np.clip(flexor, lo, hi), np.clip(extensor, lo, hi)
