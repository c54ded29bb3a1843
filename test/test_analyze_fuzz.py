"""`analyze` on damaged and foreign files: one clear error line, never a traceback.

A small bag of one actuator's step is written with our writer, then cut short at many
offsets, has bytes flipped and overwritten under an intact summary, and is replaced by
random bytes and by files too short to be MCAP. Each goes through `analyze.main` in this
process; whatever it meets, it must return 0 (a report), 1 (no step) or 2 (one line
`analyze: ...` on stderr), and random bytes must be called "not an MCAP file".
"""

from __future__ import annotations

import io
import random
import shutil
import struct
from pathlib import Path

from bag_order import assert_bags_in_log_time_order
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
import pytest
import yaml

pytest.importorskip('rclpy')
msgs = pytest.importorskip('tendon_actuator_msgs.msg')
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from tendon_actuator_driver.lab import analyze, bag  # noqa: E402

BASE_NS = 1_700_000_000_000_000_000
RATE = 200  # Hz


def write_step_bag(path: Path) -> None:
    """3 s of one actuator at 200 Hz: 0 N, then a first-order step to 100 N at 1 s."""
    state_type = 'tendon_actuator_msgs/msg/ActuatorState'
    with bag.Rosbag2Writer(path, chunk_size=8192) as writer:
        writer.add_topic('/a/state', state_type, bag.message_definition(state_type))
        writer.add_topic('/a/tension_command', 'std_msgs/msg/Float64',
                         bag.message_definition('std_msgs/msg/Float64'))
        tension = 0.0
        for i in range(3 * RATE):
            t = BASE_NS + i * 1_000_000_000 // RATE
            setpoint = 100.0 if i >= RATE else 0.0
            tension += (setpoint - tension) * 0.05
            state = msgs.ActuatorState(name='a', measured=True, mode=1, tension=tension,
                                       tension_setpoint=setpoint, tendon_length=0.1)
            state.header.stamp.sec, state.header.stamp.nanosec = divmod(t, 1_000_000_000)
            if i % 20 == 0:
                writer.write('/a/tension_command', serialize_message(Float64(data=setpoint)),
                             t)
            writer.write('/a/state', serialize_message(state), t)


@pytest.fixture(scope='module')
def good_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('fuzz') / 'good'
    write_step_bag(path)
    assert_bags_in_log_time_order(path)
    return path


def run_analyze(target: Path, out: Path, capsys) -> tuple:
    """Run analyze on `target`; its exit status and stderr. Anything raised fails the test."""
    code = analyze.main(['analyze', str(target), '--out', str(out), '--no-plots',
                         '--format', 'md'])
    captured = capsys.readouterr()
    assert code in (0, 1, 2), (target, code)
    if code == 2:
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('analyze: '), captured.err
    return code, captured.err


def test_the_intact_bag_gives_a_report(good_bag, tmp_path, capsys):
    code, err = run_analyze(good_bag, tmp_path / 'out', capsys)
    assert code == 0, err
    assert '100.0' in (tmp_path / 'out' / 'report.md').read_text()


@pytest.mark.parametrize('fmt, magic', [('svg', b'<?xml'), ('pdf', b'%PDF-')])
def test_figures_in_the_format_asked_for(good_bag, tmp_path, capsys, fmt, magic):
    out = tmp_path / 'out'
    assert analyze.main(['analyze', str(good_bag), '--out', str(out), '--plot-format', fmt,
                         '--dpi', '150']) == 0
    figures = sorted(p.name for p in out.iterdir() if p.suffix == f'.{fmt}')
    assert figures == [f'length.{fmt}', f'steps.{fmt}', f'tension.{fmt}']
    assert all((out / f).read_bytes().startswith(magic) for f in figures)
    md = (out / 'report.md').read_text()
    assert ('[steps (PDF)](steps.pdf)' if fmt == 'pdf' else '![steps](steps.svg)') in md
    assert 'wrote report.md, report.csv, tension.' + fmt in capsys.readouterr().out


def test_cut_short_at_many_offsets(good_bag, tmp_path, capsys):
    source = next(good_bag.glob('*.mcap')).read_bytes()
    offsets = sorted(set(list(range(0, 80)) + list(range(80, len(source), 997))
                         + list(range(len(source) - 200, len(source), 5)) + [len(source) - 1]))
    codes = {}
    for offset in offsets:
        target = tmp_path / 'cut.mcap'
        target.write_bytes(source[:offset])
        codes[offset], err = run_analyze(target, tmp_path / 'out', capsys)
        if offset < 8:
            assert 'not an MCAP file' in err, (offset, err)
    # A cut past the first chunks still gives the step: read up to the last intact record.
    half = max(o for o in offsets if o <= len(source) // 2)
    assert codes[len(source) - 1] == 0 and codes[half] in (0, 1)


def test_flipped_and_overwritten_bytes(good_bag, tmp_path, capsys):
    source = next(good_bag.glob('*.mcap')).read_bytes()
    rng = random.Random(15)
    for trial in range(150):
        data = bytearray(source)
        if trial % 3 == 0:  # one bit anywhere
            position = rng.randrange(len(data))
            data[position] ^= 1 << rng.randrange(8)
        elif trial % 3 == 1:  # a run of chunk bytes overwritten, the summary intact
            position = rng.randrange(8, len(data) // 2)
            data[position:position + 16] = rng.randbytes(16)
        else:  # an 8-byte length or time field set to all ones
            position = rng.randrange(8, len(data) - 8)
            data[position:position + 8] = b'\xff' * 8
        target = tmp_path / 'damaged.mcap'
        target.write_bytes(bytes(data))
        run_analyze(target, tmp_path / 'out', capsys)


@pytest.mark.parametrize('size', [0, 1, 8, 12, 20, 100, 5000, 200_000])
def test_random_bytes_are_not_an_mcap_file(tmp_path, capsys, size):
    target = tmp_path / 'random.mcap'
    target.write_bytes(random.Random(size).randbytes(size))
    code, err = run_analyze(target, tmp_path / 'out', capsys)
    assert code == 2 and 'not an MCAP file' in err, err


@pytest.mark.parametrize('size', [8, 9, 12, 16, 20, 44])
def test_just_the_magic_and_a_little_more(tmp_path, capsys, size):
    """The opening magic and then less than a header: a file cut right at its start."""
    target = tmp_path / 'short.mcap'
    target.write_bytes((bag.MCAP_MAGIC + b'\x01' + struct.pack('<Q', 40) + bytes(64))[:size])
    code, err = run_analyze(target, tmp_path / 'out', capsys)
    assert code == 2 and 'analyze: ' in err


def test_a_bag_directory_with_damaged_metadata(good_bag, tmp_path, capsys):
    target = tmp_path / 'bag'
    shutil.copytree(good_bag, target)
    (target / 'metadata.yaml').write_bytes(b'\xff\xfe: [')
    code, err = run_analyze(target, tmp_path / 'out', capsys)
    assert code == 2 and 'metadata' in err


# --- a damaged chunk costs its own messages, not the rest --------------------------------


def chunks_of(mcap: Path) -> list:
    """(offset, length, messages) of each chunk, from mcap's own reader of the intact file."""
    data = mcap.read_bytes()
    with open(mcap, 'rb') as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    chunks = []
    for i in indexes:
        stream = StreamReader(io.BytesIO(
            data[i.chunk_start_offset:i.chunk_start_offset + i.chunk_length]), skip_magic=True)
        chunks.append((i.chunk_start_offset, i.chunk_length,
                       sum(isinstance(r, Message) for r in _until_end(stream.records))))
    return chunks


def _until_end(records) -> list:
    """The records of a StreamReader over one record's bytes (it raises at their end)."""
    found = []
    try:
        for record in records:
            found.append(record)
    except EndOfFile:
        pass
    return found


def data_section_end(mcap: Path) -> int:
    """Where the last chunk's message indexes end: a recording killed after its last chunk."""
    with open(mcap, 'rb') as f:
        last = make_reader(f).get_summary().chunk_indexes[-1]
    return last.chunk_start_offset + last.chunk_length + last.message_index_length


@pytest.mark.parametrize('damage', ['20 bytes flipped', 'length field'])
@pytest.mark.parametrize('summary', ['intact', 'cut off'])
def test_a_damaged_chunk_costs_only_its_own_messages(good_bag, tmp_path, capsys, damage,
                                                     summary):
    source = next(good_bag.glob('*.mcap'))
    total = analyze.read_bag(good_bag).message_counts
    chunks = chunks_of(source)
    offset, length, lost = chunks[len(chunks) // 3]
    data = bytearray(source.read_bytes())
    if damage == 'length field':
        data[offset + 1:offset + 9] = b'\xff' * 8
    else:
        data[offset + length // 2:offset + length // 2 + 20] = bytes(
            b ^ 0xff for b in data[offset + length // 2:offset + length // 2 + 20])
    if summary == 'cut off':
        data = data[:data_section_end(source)]
    target = tmp_path / 'damaged'
    shutil.copytree(good_bag, target)
    next(target.glob('*.mcap')).write_bytes(bytes(data))
    if damage == 'length field' and summary == 'intact':
        lost = 0  # the index has the chunk's length: mcap reads it too
    else:
        with pytest.raises(Exception):  # the mcap library stops at the damaged chunk
            with open(next(target.glob('*.mcap')), 'rb') as f:
                list(make_reader(f, validate_crcs=True).iter_messages())
    got = analyze.read_bag(target)
    assert sum(got.message_counts.values()) == sum(total.values()) - lost
    if not lost:
        assert not got.damage
        return
    assert len(got.series['a']) > 0.9 * total['/a/state']
    [note] = got.damage
    assert f'at byte {offset} ' in note and 'left out' in note, note
    if summary == 'intact':  # the index says when and what
        assert f'{lost} messages' in note and 'log time' in note, note
    if damage != 'length field':
        assert 'CRC mismatch' in note, note
    code, err = run_analyze(target, tmp_path / 'out', capsys)
    assert code == 0, err
    assert f'at byte {offset} ' in (tmp_path / 'out' / 'report.md').read_text()


def test_a_bag_killed_inside_a_chunk_keeps_every_chunk_before(good_bag, tmp_path):
    source = next(good_bag.glob('*.mcap'))
    offset, length, _ = chunks_of(source)[-2]
    target = tmp_path / 'cut.mcap'
    target.write_bytes(source.read_bytes()[:offset + length // 2])
    got = analyze.read_bag(target)
    kept = sum(n for o, _, n in chunks_of(source) if o < offset)
    assert sum(got.message_counts.values()) == kept
    [note] = got.damage
    assert 'cut short' in note and f'at byte {offset} ' in note, note


# --- bags without any state message say why ----------------------------------------------


def test_a_state_topic_without_messages_is_named(tmp_path, capsys):
    state_type = 'tendon_actuator_msgs/msg/ActuatorState'
    with bag.Rosbag2Writer(tmp_path / 'empty') as writer:
        writer.add_topic('/x/state', state_type, bag.message_definition(state_type))
    code, err = run_analyze(tmp_path / 'empty', tmp_path / 'out', capsys)
    assert code == 2 and 'topic /x/state' in err and 'has no messages' in err, err
    code, err = run_analyze(next((tmp_path / 'empty').glob('*.mcap')), tmp_path / 'out', capsys)
    assert code == 2 and 'topic /x/state' in err and 'has no messages' in err, err


def test_an_mcap_cut_to_its_magic_says_what_metadata_yaml_claims(good_bag, tmp_path, capsys):
    target = tmp_path / 'bag'
    shutil.copytree(good_bag, target)
    claimed = yaml.safe_load((target / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']['message_count']
    next(target.glob('*.mcap')).write_bytes(bag.MCAP_MAGIC)
    code, err = run_analyze(target, tmp_path / 'out', capsys)
    assert code == 2 and 'cut short' in err and f'metadata.yaml says {claimed} messages' in err
    assert '/a/state: 600' in err, err
