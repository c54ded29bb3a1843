"""The strict-order check every bag the tests write must pass.

Reads an MCAP file front to back with the `mcap` library's StreamReader, as a reader
without the index does (`mcap doctor --strict-message-order`, Foxglove's streaming
fallback, rosbag2 reading a killed bag), and checks that log times never decrease in
file order. A file cut short by a kill is checked up to its cut.
"""

from __future__ import annotations

from pathlib import Path
from typing import List

from mcap.exceptions import McapError
from mcap.records import Message
from mcap.stream_reader import StreamReader


def log_times_in_file_order(mcap_path: Path) -> List[int]:
    """Log times of the file's messages, in the order they are stored, up to any cut."""
    times: List[int] = []
    with open(mcap_path, 'rb') as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Message):
                    times.append(record.log_time)
        except (McapError, EOFError):  # the cut of a killed recording
            pass
    return times


def out_of_order(mcap_path: Path) -> List[int]:
    """Indexes (in file order) of the messages logged earlier than the one before."""
    times = log_times_in_file_order(mcap_path)
    return [i for i in range(1, len(times)) if times[i] < times[i - 1]]


def assert_bags_in_log_time_order(root: Path) -> int:
    """Check every .mcap file under `root`; return how many messages were checked."""
    checked = 0
    for path in sorted(Path(root).rglob('*.mcap')):
        late = out_of_order(path)
        assert not late, (f'{path}: {len(late)} messages earlier than the one before them'
                          f' in the file (first at message {late[0]})')
        checked += len(log_times_in_file_order(path))
    return checked
