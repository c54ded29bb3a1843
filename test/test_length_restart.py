"""The tendon length survives a restart; a tampered or inconsistent store is refused."""

from __future__ import annotations

import json

import pytest
from conftest import StateWatcher

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from tendon_actuator_msgs.srv import SetLengthReference  # noqa: E402


def params(store, seed=5):
    return {'actuators': ['a'], 'sim.seed': seed, 'a.sim.slack': 0.0, 'diagnostics_rate': 10.0,
            'length_store': str(store), 'enable_on_activate': False}


def start(node_process, client, store, seed=5):
    proc = node_process('sim', params=params(store, seed))
    w = StateWatcher(client, ['a'])
    w.wait_measured()
    return proc, w


def test_restart_restores_then_refuses_tampered_and_inconsistent(
        node_process, client, tmp_path):
    store = tmp_path / 'lengths.json'
    proc, w = start(node_process, client, store)
    assert not w.last('a').length_referenced
    r = client.call(SetLengthReference, '/a/set_length_reference',
                    SetLengthReference.Request(length=0.3))
    assert r.success
    w.wait_state('a', lambda m: m.length_referenced, 2.0, 'referenced')
    assert proc.stop() == 0
    saved = json.loads(store.read_text())
    assert saved['actuators']['a']['length'] == pytest.approx(0.3, abs=1e-4)

    # Same bench, spool untouched: the reference comes back.
    proc, w = start(node_process, client, store)
    m = w.wait_state('a', lambda m: m.length_referenced, 2.0, 'restored reference')
    assert m.tendon_length == pytest.approx(0.3, abs=1e-4)
    # Wait for the words themselves: a status sent before the loop's first cycle may
    # still say 'no reference set'.
    st, v = w.wait_diag('a', lambda st, v: v['length'] == 'restored from the length store',
                        3.0, 'restored, on /diagnostics')
    assert proc.stop() == 0
    good = store.read_text()

    # A hand-edited store: refused, the length unreferenced, and said so.
    document = json.loads(good)
    document['actuators']['a']['length'] = 0.5
    store.write_text(json.dumps(document))
    proc, w = start(node_process, client, store)
    st, v = w.wait_diag('a', lambda st, v: 'checksum mismatch' in v['length'], 3.0,
                        'refusal on /diagnostics')
    assert not w.last('a').length_referenced
    assert st.level == DiagnosticStatus.WARN and 'checksum mismatch' in v['length']
    proc.stop()
    assert 'length store refused, lengths unreferenced' in proc.output()

    # The store is sound but the spool is elsewhere (another bench, a moved spool).
    store.write_text(good)
    proc, w = start(node_process, client, store, seed=6)
    st, v = w.wait_diag('a', lambda st, v: 'disagrees' in v['length'], 3.0, 'mismatch')
    assert not w.last('a').length_referenced
    assert st.level == DiagnosticStatus.WARN and 'disagrees' in v['length']
    # The whole reason, once, in the log too: not only in diagnostics.
    proc.stop()
    lines = [line for line in proc.output().splitlines() if 'disagrees' in line]
    assert len(lines) == 1 and v['length'] in lines[0], proc.output()
    assert lines[0].endswith('set the length again'), lines[0]
