"""Benchmark: what each reader gets out of a bag with one damaged chunk.

    tools/setup.sh python test/bench_damaged_bag.py

Writes an 8-actuator bag (5000 ActuatorState messages per actuator, 40000 in all,
~8.5 MB) with `Rosbag2Writer`, flips 20 bytes at a third of the file (inside a chunk),
and reads it with the `mcap` library (`make_reader`, CRCs checked), `rosbags` and
`mcap_salvage.read_mcap` (what `analyze` and `recover` use); then the same with the
file cut at 95 % (no summary, as a killed recording leaves it). Prints messages read and
seconds. Not a test: it prints figures.
"""

from __future__ import annotations

from pathlib import Path
import shutil
import tempfile
import time

from mcap.reader import make_reader
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from tendon_actuator_msgs.msg import ActuatorState

from tendon_actuator_driver.lab import bag
from tendon_actuator_driver.lab.mcap_salvage import read_mcap

STATE = 'tendon_actuator_msgs/msg/ActuatorState'


def write(path: Path) -> Path:
    with bag.Rosbag2Writer(path) as writer:
        for k in range(8):
            writer.add_topic(f'/a{k}/state', STATE, bag.message_definition(STATE))
        for i in range(5000):
            for k in range(8):
                state = ActuatorState(name=f'a{k}', measured=True, tension=float(i))
                writer.write(f'/a{k}/state', serialize_message(state),
                             1_700_000_000_000_000_000 + i * 2_000_000 + k)
    return next(path.glob('*.mcap'))


def readers(bag_dir: Path) -> None:
    mcap_file = next(bag_dir.glob('*.mcap'))
    for name, read in (
            ('mcap make_reader', lambda: sum(1 for _ in make_reader(
                open(mcap_file, 'rb'), validate_crcs=True).iter_messages(
                    log_time_order=False))),
            ('rosbags', lambda: sum(1 for _ in Reader(bag_dir).__enter__().messages())),
            ('mcap_salvage', lambda: len(read_mcap(mcap_file).messages))):
        start = time.perf_counter()
        try:
            got = f'{read()} messages'
        except Exception as e:  # noqa: B902 - a benchmark reports whatever a reader raises
            got = f'fails: {type(e).__name__}: {str(e)[:60]}'
        print(f'  {name:18s} {got} ({time.perf_counter() - start:.2f} s)')


def main() -> int:
    root = Path(tempfile.mkdtemp())
    try:
        intact = write(root / 'intact')
        print(f'intact file, {intact.stat().st_size} bytes:')
        readers(root / 'intact')
        data = bytearray(intact.read_bytes())
        at = len(data) // 3
        data[at:at + 20] = bytes(b ^ 0xff for b in data[at:at + 20])
        for name, cut in (('20 bytes flipped at a third', len(data)),
                          ('the same, cut at 95 % (no summary)', int(0.95 * len(data)))):
            target = root / name.replace(' ', '_')
            shutil.copytree(root / 'intact', target)
            next(target.glob('*.mcap')).write_bytes(bytes(data[:cut]))
            print(f'{name}:')
            readers(target)
            for part in read_mcap(next(target.glob('*.mcap'))).skipped:
                print(f'  left out: {part.length} bytes at byte {part.offset} ({part.reason}'
                      + (f', {sum(part.messages.values())} messages' if part.messages else '')
                      + ')')
    finally:
        shutil.rmtree(root)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
