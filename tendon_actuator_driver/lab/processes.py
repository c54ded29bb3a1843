"""The processes an experiment runs beside itself: the recorder and, with --sim, the sim."""

from __future__ import annotations

from pathlib import Path
import signal
import subprocess
import sys
import tempfile
from typing import Sequence, TYPE_CHECKING

from .bag import is_complete_mcap, METADATA_FILE

if TYPE_CHECKING:
    from .experiment import Experiment


class ExperimentError(Exception):
    """The experiment cannot go on: say what is wrong and stop."""


class Recording:
    """The `recorder` executable in its own process, for the duration of a run."""

    def __init__(self, bag: Path, topics: Sequence[str], use_sim_time: bool) -> None:
        self.bag = bag
        # The recorder's own topic discovery (every 100 ms): wait_ready waits for it.
        cmd = [sys.executable, '-m', 'tendon_actuator_driver.lab.recorder', '-o', str(bag),
               *topics,
               '--ros-args', '-p', f'use_sim_time:={"true" if use_sim_time else "false"}']
        self.process = subprocess.Popen(cmd)

    def wait_ready(self, experiment: Experiment, topics: Sequence[str], timeout: float) -> None:
        """Wait until the recorder subscribes to every one of `topics`."""
        def ready() -> bool:
            if self.process.poll() is not None:
                raise ExperimentError(f'the recorder exited with {self.process.returncode} '
                                      'before recording')
            return all(any(info.node_name == 'recorder'
                           for info in experiment.node.get_subscriptions_info_by_topic(t))
                       for t in topics)
        experiment.spin_until(ready, timeout, f'the recorder to subscribe to {", ".join(topics)}')

    def stop(self, timeout: float = 30.0) -> int:
        """Ask the recorder to close the bag (SIGINT) and wait; its exit status."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
        return self.process.returncode

    def complete(self) -> bool:
        """Whether the bag was closed: metadata.yaml and every MCAP file with its footer."""
        files = sorted(self.bag.glob('*.mcap'))
        return (self.bag / METADATA_FILE).exists() and bool(files) and all(
            is_complete_mcap(f) for f in files)


def default_sim_config() -> Path:
    """Return the package's two-actuator configuration, installed or in the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory('tendon_actuator')) / 'config'
    except (ImportError, LookupError):
        path = Path(__file__).resolve().parents[2] / 'config'
    return path / 'two_actuators.yaml'


class SimProcess:
    """The sim node in its own process, for --sim; its output kept for when it fails."""

    def __init__(self, params_file: Path) -> None:
        self.log = tempfile.TemporaryFile('w+')
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'tendon_actuator_sim.main', '--ros-args',
             '--params-file', str(params_file)], stdout=self.log, stderr=subprocess.STDOUT)

    def check(self) -> None:
        """Raise ExperimentError, with the sim's last output, if it has exited."""
        if self.process.poll() is not None:
            self.log.seek(0)
            tail = ''.join(self.log.readlines()[-10:])
            raise ExperimentError(f'the sim exited with {self.process.returncode}:\n{tail}')

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
        self.log.close()
