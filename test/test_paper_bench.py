"""The paper's rise times: bench hypotheses against Tables 4-5 (pure module, short runs)."""

import numpy as np
import pytest

from tendon_actuator_driver.lab.report import PAPER_RISE_MS
from tendon_actuator_sim import paper_bench as pb


def test_bench_path_filters_delays_and_holds():
    path = pb.BenchPath(measure_tau=np.array([0.0, 0.009]), hold=np.array([0.001, 0.003]),
                        delay=np.array([0.002, 0.0]), record_tau=np.array([0.0, 0.0]))
    y = [path.measure(np.array([0.0, 0.0])), path.measure(np.array([10.0, 10.0]))]
    assert y[1][0] == 10.0                       # no filter: the reading as is
    assert y[1][1] == pytest.approx(1.0)         # alpha = 1 ms / (9 ms + 1 ms)
    out = [path.actuate(np.array([k + 1.0, k + 1.0])) for k in range(6)]
    assert [o[0] for o in out] == [0.0, 0.0, 1.0, 2.0, 3.0, 4.0]   # 2 ms late
    assert [o[1] for o in out] == [1.0, 1.0, 1.0, 4.0, 4.0, 4.0]   # held 3 ms


def test_hypotheses_map_parameters_and_names():
    v = pb.hypothesis('creep').variant({'creep_compliance': 1e-5, 'creep_time': 0.3})
    assert dict(v.plant) == {'creep_compliance': 1e-5, 'creep_time': 0.3}
    v = pb.hypothesis('slow-loop').variant({'hold': 0.01, 'delay': 0.02})
    assert (v.hold, v.delay, v.plant) == (0.01, 0.02, ())
    assert len(pb.hypothesis('current-voltage-limit').points()) == 12
    with pytest.raises(ValueError, match='known: setpoint-filter'):
        pb.hypothesis('nope')
    assert pb.main(['--hypothesis', 'nope']) == 2


def test_our_bench_is_fast_and_the_closest_point_is_slow_but_does_not_fit():
    name, values, base = pb.CLOSEST
    closest = pb.hypothesis(name).variant(values)
    ours, near = pb.evaluate([pb.Variant(), closest], seed=1, base=base)
    # Ours: FF-PID rises in a few hundred ms at most, against the paper's 450-680 ms.
    assert np.all(ours.rise['FF-PID'] < 0.3)
    assert not ours.fits()
    # The closest: FF-PID at 100 N and PID at 300 N within 25 % of Table 4, FF-PID the
    # faster at 100-300 N (the paper's sign) ...
    res = near.residuals()
    assert abs(res['rise FF-PID'][1]) <= 0.25
    assert abs(res['rise PID'][5]) <= 0.25
    assert np.all(near.rise['PID'][1:] > near.rise['FF-PID'][1:])
    assert near.rise['FF-PID'][1] == pytest.approx(PAPER_RISE_MS[100.0][1] * 1e-3, rel=0.25)
    # ... but not at 50 N, and Table 5 is missed by more than a point: no fit.
    assert near.rise['FF-PID'][0] < near.rise['PID'][0]
    assert not near.finding() and not near.fits()
