"""The actuator's physics and algorithms, pure: shared by the driver, the sim and the lab.

The plant, the tension controller, the length observer, calibration, step metrics,
tuning and the safety state machine. Plain Python and numpy: nothing here imports rclpy,
python-can, a file format (mcap, yaml) or matplotlib, nor any other room of the package,
so it is tested on its own and used by every backend alike.
"""

from .calibration import (FeedforwardFit, fit_feedforward, PAPER_DUTIES, steady_state_value,
                          sweep_steady_tensions)
from .controller import (ControllerGains, PAPER_FF_PID, PAPER_PID, TensionController,
                         TUNED)
from .metrics import find_steps, step_metrics, StepMetrics
from .observer import (calibrate_initial_length, calibrate_ks, KsFit, LengthObserver,
                       unwrap_angle)
from .plant import Plant, PlantParams, PlantSensors

__all__ = [
    'FeedforwardFit', 'fit_feedforward', 'PAPER_DUTIES', 'steady_state_value',
    'sweep_steady_tensions',
    'ControllerGains', 'PAPER_FF_PID', 'PAPER_PID', 'TensionController', 'TUNED',
    'find_steps', 'step_metrics', 'StepMetrics',
    'calibrate_initial_length', 'calibrate_ks', 'KsFit', 'LengthObserver', 'unwrap_angle',
    'Plant', 'PlantParams', 'PlantSensors',
]
