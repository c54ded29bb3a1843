"""The length store: atomic, checksummed, and honest about what a single-turn sensor knows."""

from __future__ import annotations

import json
import math

import pytest
from conftest import SPECIAL_FILES, not_a_regular_file

from tendon_actuator_driver.runtime import length_store
from tendon_actuator_driver.runtime.length_store import StoredLength, StoreError, check

TWO_PI = 2 * math.pi


def test_round_trip(tmp_path):
    path = tmp_path / 'sub' / 'store.json'
    entries = {'a': StoredLength(31.4, 1.25, 0.2), 'b': StoredLength(-3.0, 6.2, -0.01)}
    length_store.save(path, entries)
    assert length_store.load(path) == entries
    assert list(path.parent.iterdir()) == [path]  # no temporary file left behind


def test_missing_store_is_empty(tmp_path):
    assert length_store.load(tmp_path / 'none.json') == {}


@pytest.mark.parametrize('tamper', [
    lambda d: d['actuators']['a'].__setitem__('length', 0.3),
    lambda d: d['actuators'].pop('a'),
    lambda d: d.__setitem__('sha256', '0' * 64),
    lambda d: d.__setitem__('version', 2),
])
def test_tampered_store_is_refused(tmp_path, tamper):
    path = tmp_path / 'store.json'
    length_store.save(path, {'a': StoredLength(2.0, 2.0, 0.25)})
    document = json.loads(path.read_text())
    tamper(document)
    path.write_text(json.dumps(document))
    with pytest.raises(StoreError):
        length_store.load(path)


def test_garbage_is_refused(tmp_path):
    path = tmp_path / 'store.json'
    path.write_text('{"format": "tendon_actuator/length_store", "version": 1, ')
    with pytest.raises(length_store.StoreFormatError, match='not JSON'):
        length_store.load(path)


def test_failed_write_keeps_the_old_store(tmp_path, monkeypatch):
    path = tmp_path / 'store.json'
    old = {'a': StoredLength(1.0, 1.0, 0.1)}
    length_store.save(path, old)

    def crash(*args, **kwargs):
        raise OSError('disk full')
    monkeypatch.setattr(length_store.os, 'fsync', crash)
    with pytest.raises(OSError):
        length_store.save(path, {'a': StoredLength(9.0, 3.0, 0.9)})
    monkeypatch.undo()
    assert length_store.load(path) == old
    assert list(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize('turns', [0, 3, -2, 40])
@pytest.mark.parametrize('saved_raw, new_raw', [
    (1.0, 1.01), (0.005, TWO_PI - 0.01), (TWO_PI - 0.004, 0.02),
])
def test_consistent_reading_restores_the_turn_count(turns, saved_raw, new_raw):
    cumulative = turns * TWO_PI + saved_raw
    ok, offset, reason = check(StoredLength(cumulative, saved_raw, 0.1), new_raw, 0.05)
    assert ok and 'restored' in reason
    restored = cumulative + offset
    assert restored % TWO_PI == pytest.approx(new_raw % TWO_PI, abs=1e-12)
    assert abs(restored - cumulative) < 0.05


def test_moved_spool_is_refused():
    ok, offset, reason = check(StoredLength(10.0, 1.0, 0.1), 1.3, 0.05)
    assert not ok and offset == pytest.approx(0.3) and 'moved' in reason


@pytest.mark.parametrize('document', [
    [], {'a': 1}, {'format': 'tendon_actuator/length_store', 'version': 1, 'actuators': []},
    {'format': 'tendon_actuator/length_store', 'version': 1,
     'actuators': {'a': {'cumulative_angle': 1.0, 'hall_angle': 'x', 'length': 0.1}}},
    {'format': 'tendon_actuator/length_store', 'version': 1,
     'actuators': {'a': {'cumulative_angle': 1.0}}},
])
def test_a_file_that_is_not_a_store_is_told_apart(tmp_path, document):
    """Valid JSON of the wrong shape: StoreFormatError (the node then refuses to start)."""
    path = tmp_path / 'store.json'
    path.write_text(json.dumps(document))
    with pytest.raises(length_store.StoreFormatError):
        length_store.check_format(path)
    with pytest.raises(length_store.StoreFormatError):
        length_store.load(path)


def test_a_damaged_store_is_not_a_format_error(tmp_path):
    path = tmp_path / 'store.json'
    length_store.save(path, {'a': StoredLength(2.0, 2.0, 0.25)})
    length_store.check_format(path)  # sound: passes
    path.write_text(path.read_text().replace('0.25', '0.35'))
    length_store.check_format(path)  # damaged, not foreign: refused by load alone
    with pytest.raises(StoreError, match='checksum') as caught:
        length_store.load(path)
    assert not isinstance(caught.value, length_store.StoreFormatError)


def test_default_paths_follow_the_resolved_name_and_the_backend(monkeypatch):
    monkeypatch.setenv('ROS_HOME', '/home/u/.ros')
    paths = {length_store.default_path(name, kind)
             for name in ('/tendon_actuator', '/left', '/arm/left') for kind in ('sim', 'can')}
    assert len(paths) == 6
    assert length_store.default_path('/arm/left', 'can') == \
        '/home/u/.ros/tendon_actuator/arm/left.can.json'


@pytest.mark.parametrize('value, off', [('', True), ('off', True), ('OFF', True),
                                        ('none', True), ('/tmp/x.json', False)])
def test_off_words(value, off):
    assert length_store.is_off(value) is off


#: Files that are not JSON, each someone else's (issue 21.10): refused, never written over.
NOT_JSON = {
    'passwd': b'root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/sbin/nologin\n',
    'yaml config': b'/**:\n  ros__parameters:\n    actuators: [biceps]\n',
    'empty': b'',
    '0xff bytes': b'\xff' * 64,
}


@pytest.mark.parametrize('content', list(NOT_JSON.values()), ids=list(NOT_JSON))
def test_a_file_that_is_not_json_is_someone_elses(tmp_path, content):
    path = tmp_path / 'store.json'
    path.write_bytes(content)
    with pytest.raises(length_store.StoreFormatError, match='not a length store'):
        length_store.check_format(path)
    with pytest.raises(length_store.StoreFormatError):
        length_store.load(path)
    assert path.read_bytes() == content


@pytest.mark.parametrize('special', SPECIAL_FILES)
def test_only_a_regular_file_is_read(tmp_path, special):
    """`/dev/zero` was read forever (8 GB resident in a minute); a FIFO would block."""
    special = not_a_regular_file(tmp_path, special)
    with pytest.raises(length_store.StoreFormatError, match='not a regular file'):
        length_store.check_format(special)
    with pytest.raises(length_store.StoreFormatError, match='not a regular file'):
        length_store.load(special)


def test_what_is_read_is_bounded(tmp_path, monkeypatch):
    path = tmp_path / 'store.json'
    length_store.save(path, {'a': StoredLength(1.0, 1.0, 0.1)})
    monkeypatch.setattr(length_store, 'MAX_BYTES', path.stat().st_size - 1)
    with pytest.raises(length_store.StoreFormatError, match='larger than'):
        length_store.check_format(path)
