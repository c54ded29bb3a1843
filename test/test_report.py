"""Step reports on their own: synthetic series with known responses, tables, CSV, plots."""

from __future__ import annotations

import csv
import io
import math
import struct

import numpy as np
import pytest

from tendon_actuator_driver.lab import plots, report, tables
from tendon_actuator_driver.lab.report import ActuatorSeries

DT = 1e-3
T0_NS = 1_700_000_000_000_000_000
TAU = 0.1


def staircase(setpoints, hold, rest, dt=DT):
    """The paper's protocol as a setpoint signal: rest, hold each setpoint, rest..."""
    t = np.arange(0.0, rest + len(setpoints) * (hold + rest), dt)
    r = np.zeros_like(t)
    for k, sp in enumerate(setpoints):
        start = rest + k * (hold + rest)
        r[(t >= start - 1e-9) & (t < start + hold - 1e-9)] = sp
    return t, r


def first_order(t, r, tau, gain=1.0):
    """Exact response of tau y' + y = gain r to a piecewise-constant r on a grid."""
    y = np.zeros_like(r)
    a = math.exp(-(t[1] - t[0]) / tau)
    for k in range(1, t.size):
        y[k] = a * y[k - 1] + (1 - a) * gain * r[k - 1]
    return y


def series(t, r, y, name='a', mode=None, length=None, log_offset_ns=0, **kw):
    n = t.size
    stamps = T0_NS + np.round(t * 1e9).astype(np.int64)
    return ActuatorSeries(  # copies: a test may change them, the fixture must not change
        name=name, stamp_ns=stamps, tension=np.array(y), setpoint=np.array(r),
        length=np.zeros(n) if length is None else length, duty=np.zeros(n),
        mode=np.full(n, report.MODE_TENSION) if mode is None else mode,
        measured=np.ones(n, bool), log_ns=stamps + log_offset_ns, **kw)


@pytest.fixture(scope='module')
def paper_run():
    t, r = staircase(report.PAPER_RISE_MS, hold=3.0, rest=2.0)
    return t, r, first_order(t, r, TAU, gain=0.99)


def test_default_steady_window_is_the_papers_for_its_protocol():
    assert report.default_steady_window(3.0) == (2.5, 3.0)
    np.testing.assert_allclose(report.default_steady_window(0.9), (0.6, 0.9))


def test_paper_protocol_steps_and_metrics(paper_run):
    t, r, y = paper_run
    found = report.analyze_steps(series(t, r, y), T0_NS)
    assert found.setpoint_source == 'state'
    assert found.skipped == []
    steps = found.steps
    assert [s.metrics.setpoint for s in steps] == list(report.PAPER_RISE_MS)
    assert [s.number for s in steps] == [1, 2, 3, 4, 5, 6]
    for k, s in enumerate(steps):
        m = s.metrics
        np.testing.assert_allclose(m.start_time, 2.0 + 5.0 * k, atol=DT)
        np.testing.assert_allclose(s.steady_window, (2.5, 3.0), atol=DT)
        # tau ln 9 for a first-order lag, whatever the sample grid
        np.testing.assert_allclose(m.rise_time, TAU * math.log(9.0), rtol=1e-2)
        np.testing.assert_allclose(m.steady_state_error, 0.01, rtol=1e-3)
        assert m.overshoot < 1e-6
        np.testing.assert_allclose(m.settling_time, TAU * math.log(20.0), rtol=2e-2)


def test_releases_are_left_out_unless_asked(paper_run):
    t, r, y = paper_run
    steps = report.analyze_steps(series(t, r, y), T0_NS, include_release=True).steps
    assert [s.metrics.setpoint for s in steps] == [v for sp in report.PAPER_RISE_MS
                                                   for v in (sp, 0.0)]


def test_fixed_steady_window_and_time_origin(paper_run):
    t, r, y = paper_run
    steps = report.analyze_steps(series(t, r, y), T0_NS - 1_000_000_000,
                                 steady_window=(1.0, 1.5)).steps
    assert steps[0].steady_window == (1.0, 1.5)
    np.testing.assert_allclose(steps[0].metrics.start_time, 3.0, atol=DT)


def test_staircase_without_rest():
    t, r = staircase([100.0, 200.0], hold=2.0, rest=0.0)
    t = np.concatenate(([-0.5, -0.25], t))  # a baseline before the first step
    r = np.concatenate(([0.0, 0.0], r))
    y = first_order(t, r, TAU)
    steps = report.analyze_steps(series(t, r, y), T0_NS).steps
    assert [s.metrics.setpoint for s in steps] == [100.0, 200.0]
    np.testing.assert_allclose(steps[1].metrics.initial, 100.0, rtol=1e-3)


def test_unmeasured_samples_and_other_modes_do_not_count(paper_run):
    t, r, y = paper_run
    mode = np.full(t.size, report.MODE_TENSION)
    mode[(t >= 6.5) & (t < 11.5)] = report.MODE_OPEN_LOOP    # step 2 (at 7 s) open loop
    s = series(t, r, y, mode=mode)
    s.measured[t < 1.0] = False
    s.tension[t < 1.0] = np.nan
    found = report.analyze_steps(s, T0_NS)
    assert [x.metrics.setpoint for x in found.steps] == [50.0, 150.0, 200.0, 250.0, 300.0]
    assert len(found.skipped) == 1 and 'not under tension control' in found.skipped[0]


def test_setpoint_from_the_command_topic(paper_run):
    t, r, y = paper_run
    from_state = report.analyze_steps(series(t, r, y), T0_NS).steps
    change = np.flatnonzero(np.diff(r) != 0) + 1
    cmd_t = T0_NS + 7_000 + np.round(t[change] * 1e9).astype(np.int64)
    # Commands arrive with the state they produced: log times 7 us past the stamps.
    s = series(t, np.full(t.size, np.nan), y, log_offset_ns=7_000,
               command_log_ns=np.concatenate(([T0_NS], cmd_t)),
               command=np.concatenate(([0.0], r[change])))
    found = report.analyze_steps(s, T0_NS)
    assert found.setpoint_source == 'command'
    assert [x.metrics for x in found.steps] == [x.metrics for x in from_state]
    with pytest.raises(ValueError, match='no tension commands'):
        report.analyze_steps(series(t, r, y), T0_NS, setpoint_source='command')


def test_sweep_fit_from_open_loop_plateaus():
    # Duty ramps at 1/s to each plateau, holds 2 s, ramps back; tension = 500 N * duty + 5.
    dt = 0.005
    t, d = [0.0], [0.0]
    for target in (0.1, 0.2, 0.3):
        for seg_target, hold in ((target, 2.0), (0.0, 1.0)):
            while abs(d[-1] - seg_target) > 1e-12:
                step = math.copysign(min(dt, abs(seg_target - d[-1])), seg_target - d[-1])
                t.append(t[-1] + dt)
                d.append(d[-1] + step)
            for _ in range(int(hold / dt)):
                t.append(t[-1] + dt)
                d.append(seg_target)
    t, d = np.array(t), np.array(d)
    n = t.size
    s = ActuatorSeries('a', T0_NS + np.round(t * 1e9).astype(np.int64), 500.0 * d + 5.0,
                       np.zeros(n), np.zeros(n), d, np.full(n, report.MODE_OPEN_LOOP),
                       np.ones(n, bool))
    sweep = report.analyze_sweep(s)
    np.testing.assert_allclose(sweep.fit.duties, (0.1, 0.2, 0.3))
    np.testing.assert_allclose(sweep.fit.slope, 500.0, rtol=1e-9)
    np.testing.assert_allclose(sweep.fit.kff, 1 / 500.0, rtol=1e-9)
    assert report.analyze_sweep(series(t, np.zeros(n), d)) is None   # closed loop: no sweep


def _results(name, setpoints, rise=0.2, err=0.01):
    out = []
    for k, sp in enumerate(setpoints, 1):
        m = report.StepMetrics(setpoint=sp, start_time=2.0 * k, initial=0.0,
                               steady_state=sp * (1 + err), steady_state_error=err,
                               rise_time=rise, delay=0.05, overshoot=0.02, peak=sp * 1.03,
                               settling_time=math.nan if sp == 300 else 0.4,
                               settling_band=0.05)
        out.append(report.StepResult(name, k, m, 2.0 * k + 1.5, (1.0, 1.5)))
    return out


def test_pair_actuators():
    assert report.pair_actuators(['a', 'b'], ['b', 'c']) == [('b', 'b'), ('a', None),
                                                             (None, 'c')]
    assert report.pair_actuators(['biceps'], ['a']) == [('biceps', 'a')]
    assert report.pair_label('biceps', 'a') == 'biceps | a'
    assert report.pair_label('a', None) == 'a'


def test_compare_steps_by_setpoint_and_occurrence():
    left = _results('a', [100.0, 200.0, 100.0])
    right = _results('a', [100.0, 100.0, 300.0])
    pairs = report.compare_steps(left, right)
    assert [(p.setpoint, p.left is not None, p.right is not None) for p in pairs] == [
        (100.0, True, True), (200.0, True, False), (100.0, True, True), (300.0, False, True)]
    assert pairs[2].left is left[2] and pairs[2].right is right[1]


def test_text_and_markdown_tables():
    table = tables.step_table(_results('a', [100.0, 300.0]))
    text = table.text(width=None).splitlines()  # one line per row, however wide
    assert text[0].split()[:3] == ['actuator', 'step', 'setpoint']
    assert set(text[1]) <= {'-', ' '}
    assert len({len(line) for line in text[:2]}) == 1          # rule as wide as the header
    assert text[2].split()[:5] == ['a', '1', '100.0', '2.00', '200']
    assert '600 / 450' in text[2] and '4.4 / 1.1' in text[2]   # the paper's Table 4-5
    assert '–' in text[3]                                      # never settled: NaN
    md = table.markdown().splitlines()
    assert md[1].startswith('| --- | ---: |') and len(md) == 4
    assert 'paper' not in tables.step_table(_results('a', [120.0])).markdown()
    assert 'paper' not in tables.step_table(_results('a', [100.0]), paper=False).markdown()


def test_comparison_and_summary_tables():
    pairs = report.compare_steps(_results('a', [100.0, 200.0], rise=0.3),
                                 _results('a', [100.0], rise=0.15))
    table = tables.comparison_table(pairs, ('PID', 'FF-PID'))
    assert table.headers[2:4] == ['rise (ms) PID', 'rise (ms) FF-PID']
    assert table.rows[0][2:4] == ['300', '150']
    assert table.rows[1][2:4] == ['300', '–']
    summary = tables.summary_table([('PID', _results('a', [100.0, 300.0], err=0.02)),
                                    ('FF-PID', _results('a', [100.0], err=0.01))])
    assert [r[:3] for r in summary.rows] == [['a', 'PID', '2'], ['a', 'FF-PID', '1']]
    assert summary.rows[0][-2:] == ['2.00', '2.00']
    single = tables.summary_table([('run', _results('a', [100.0, 200.0]))])
    assert len(single.rows) == 1 and single.rows[0][:2] == ['a', '2']


def test_comparison_has_the_papers_values_and_tables_fit_100_columns():
    setpoints = [50.0, 100.0, 150.0, 200.0, 250.0, 300.0]
    left = tables.RunReport('PID (paper gains)', 'a bag', {
        'arm/biceps': _results('arm/biceps', setpoints, rise=0.3)})
    right = tables.RunReport('FF-PID kff=1/465', 'another bag', {
        'arm/biceps': _results('arm/biceps', setpoints, rise=0.15)})
    pairs = report.compare_steps(left.steps['arm/biceps'], right.steps['arm/biceps'])
    table = tables.comparison_table(pairs, (left.label, right.label))
    assert table.headers[2:5] == ['rise (ms) PID (paper gains)', 'rise (ms) FF-PID kff=1/465',
                                  'rise (ms) paper PID / FF-PID']
    assert table.rows[1][2:5] == ['300', '150', '600 / 450']  # 100 N: Table 4
    error = table.headers.index('error (%) paper PID / FF-PID')
    assert table.rows[1][error] == '4.4 / 1.1'  # Table 5
    assert 'paper' not in ' '.join(tables.comparison_table(pairs, ('a', 'b'), False).headers)
    assert len(table.text(width=None).splitlines()[0]) > 100  # too wide on one line

    for runs in ([left], [left, right]):
        text = tables.terminal_report(runs)
        assert max(len(line) for line in text.splitlines()) <= 100, text
        # every row's cells are still there: the wrapped blocks repeat the key columns
        for pair_row in table.rows if len(runs) == 2 else []:
            assert sum(line.startswith('arm/biceps') and f' {pair_row[1]} ' in f'{line} '
                       for line in text.splitlines()) >= 2
        assert 'measured against the steady state the run reached' in ' '.join(text.split())
        md = tables.markdown_report(runs)
        assert tables.FOOTNOTE in md and 'Table 4' in md
    wide = tables.terminal_report([left, right], width=None)
    assert max(len(line) for line in wide.splitlines()) > 100


def test_csv_is_long_and_full_precision():
    runs = [('PID', _results('a', [100.0, 300.0])), ('FF-PID', _results('b', [50.0]))]
    rows = list(csv.DictReader(io.StringIO(tables.steps_csv(runs))))
    assert [(r['run'], r['actuator'], r['setpoint_N']) for r in rows] == [
        ('PID', 'a', '100'), ('PID', 'a', '300'), ('FF-PID', 'b', '50')]
    assert float(rows[0]['rise_time_ms']) == pytest.approx(200.0)
    assert float(rows[0]['steady_state_error_pct']) == pytest.approx(1.0)
    assert rows[1]['settling_time_ms'] == ''
    assert (rows[2]['paper_rise_pid_ms'], rows[2]['paper_rise_ffpid_ms']) == ('580', '620')


def test_reports_one_run_and_two():
    one = tables.RunReport('sim', 'a bag', {'a': _results('a', [100.0, 200.0])},
                           notes=['a: something left out'])
    text = tables.terminal_report([one])
    assert 'Steps' in text and 'Per actuator' in text and 'note: a: something' in text
    md = tables.markdown_report([one], ['tension.png'])
    assert md.startswith('# Step responses\n') and '![tension](tension.png)' in md
    assert '## Steps' in md and 'Table 4' in md
    other = tables.RunReport('bench', 'another bag', {'biceps': _results('biceps', [100.0])})
    md2 = tables.markdown_report([one, other])
    assert '# Step responses: sim against bench' in md2
    assert '| a \\| biceps |' in md2                           # a pipe in a cell, escaped
    assert 'rise (ms) sim | rise (ms) bench' in md2
    assert 'a | biceps' in tables.terminal_report([one, other])
    empty = tables.RunReport('x', 'nothing', {'a': []})
    assert 'Steps' not in tables.terminal_report([empty])


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n', f'{path} is not a PNG'
    assert data[12:16] == b'IHDR'
    return struct.unpack('>II', data[16:24])


def test_plots_are_pngs(tmp_path, paper_run):
    t, r, y = paper_run
    s = series(t, r, y, length=np.cumsum(np.gradient(y)) * 1e-4)
    steps = report.analyze_steps(s, T0_NS).steps
    one = [[plots.traces_for('sim', s, T0_NS, steps)]]
    two = [[plots.traces_for('sim', s, T0_NS, steps, align_on_first_step=True),
            plots.traces_for('bench', s, T0_NS, steps[:3], align_on_first_step=True)]]
    assert two[0][0].t[0] == pytest.approx(-2.0, abs=DT)
    for panels, tag in ((one, 'one'), (two, 'two')):
        for plot in (plots.plot_tension, plots.plot_steps, plots.plot_length):
            path = tmp_path / f'{plot.__name__}_{tag}.png'
            plot(panels, path)
            width, height = png_size(path)
            assert width > 400 and height > 200


def test_figures_in_each_format_and_dpi(tmp_path, paper_run):
    t, r, y = paper_run
    s = series(t, r, y)
    panels = [[plots.traces_for('sim', s, T0_NS, report.analyze_steps(s, T0_NS).steps)]]
    plots.plot_tension(panels, tmp_path / 'low.png', dpi=50)
    plots.plot_tension(panels, tmp_path / 'high.png', dpi=200)
    low, high = png_size(tmp_path / 'low.png'), png_size(tmp_path / 'high.png')
    assert high[0] == pytest.approx(4 * low[0], rel=0.02)  # 10 in wide at 50 and 200 dpi
    plots.plot_steps(panels, tmp_path / 'steps.svg')
    plots.plot_steps(panels, tmp_path / 'steps.pdf')
    assert (tmp_path / 'steps.pdf').read_bytes()[:5] == b'%PDF-'
    svg = (tmp_path / 'steps.svg').read_text()
    assert svg.lstrip().startswith('<?xml') and '<svg' in svg
    with pytest.raises(ValueError, match='png, svg, pdf'):
        plots.plot_steps(panels, tmp_path / 'steps.jpg')
    with pytest.raises(ValueError, match='dpi'):
        plots.plot_steps(panels, tmp_path / 'steps.png', dpi=0)


def test_step_figure_has_a_panel_per_setpoint_with_rise_and_band(tmp_path, paper_run):
    t, r, y = paper_run
    two = series(t, r, y, name='b')
    steps = report.analyze_steps(series(t, r, y), T0_NS).steps
    panels = [[plots.traces_for('sim', series(t, r, y), T0_NS, steps)],
              [plots.traces_for('sim', two, T0_NS, report.analyze_steps(two, T0_NS).steps)]]
    plots.plot_steps(panels, tmp_path / 'steps.svg')
    svg = (tmp_path / 'steps.svg').read_text()
    for name in ('a', 'b'):
        for setpoint in report.PAPER_RISE_MS:
            assert svg.count(f'>{name}: {setpoint:g} N<') == 1, (name, setpoint)
    assert 'settling band (shaded)' in svg
    # The rise markers sit on the response: 10 % and 90 % of the way, tau ln 9 apart.
    for step in steps:
        (t10, y10), (t90, y90) = plots.rise_points(step)
        m = step.metrics
        assert t90 - t10 == pytest.approx(TAU * math.log(9), abs=2 * DT)
        for tp, yp in ((t10, y10), (t90, y90)):
            assert np.interp(m.start_time + tp, t, y) == pytest.approx(yp, abs=0.01 * m.setpoint)


def test_length_figure_says_when_the_length_was_unreferenced(tmp_path, paper_run):
    t, r, y = paper_run
    referenced = t > 4.0
    s = series(t, r, y, length=np.full(t.size, 0.1), length_referenced=referenced)
    panels = [[plots.traces_for('sim', s, T0_NS, [])]]
    plots.plot_length(panels, tmp_path / 'length.svg')
    svg = (tmp_path / 'length.svg').read_text()
    share = round(100 * np.mean(~referenced))
    assert f'a: length unreferenced in {share}% of the run' in svg
    assert '>length unreferenced<' in svg  # the legend of the shaded span
    s.length_referenced[:] = True
    plots.plot_length([[plots.traces_for('sim', s, T0_NS, [])]], tmp_path / 'ok.svg')
    assert 'unreferenced' not in (tmp_path / 'ok.svg').read_text()


@pytest.mark.parametrize('fmt', plots.FORMATS)
def test_the_same_report_gives_the_same_file(tmp_path, paper_run, monkeypatch, fmt):
    """Byte-identical figures from two runs, whatever the date (SOURCE_DATE_EPOCH too)."""
    t, r = staircase([100.0], hold=1.0, rest=0.5, dt=5e-3)  # small: a figure is slow
    y = first_order(t, r, TAU)
    s = series(t, r, y, length=np.full(t.size, 0.1), length_referenced=t > 1.0)
    steps = report.analyze_steps(s, T0_NS).steps
    panels = [[plots.traces_for('sim', s, T0_NS, steps),
               plots.traces_for('bench', s, T0_NS, steps)]]
    files = []
    for run, epoch in enumerate(('1000000000', None)):
        if epoch is None:
            monkeypatch.delenv('SOURCE_DATE_EPOCH', raising=False)
        else:
            monkeypatch.setenv('SOURCE_DATE_EPOCH', epoch)
        for plot in (plots.plot_steps, plots.plot_length):
            path = tmp_path / f'{run}' / f'{plot.__name__}.{fmt}'
            path.parent.mkdir(exist_ok=True)
            plot(panels, path)
            files.append(path.read_bytes())
    assert files[:2] == files[2:]
    assert b'CreationDate' not in files[0] and b'<dc:date>' not in files[0]


def test_step_figure_says_what_each_mark_is_and_draws_the_setpoint_as_recorded(
        tmp_path):
    t, r = staircase([50.0, 150.0], hold=1.0, rest=0.5, dt=2e-3)
    s = series(t, r, first_order(t, r, TAU))
    steps = report.analyze_steps(s, T0_NS).steps
    trace = plots.traces_for('sim', s, T0_NS, steps)
    for step in steps:
        window_t, _, setpoint = plots.step_window(trace, step)
        before = window_t < -1e-3
        assert before.any() and window_t.min() == pytest.approx(-0.2, abs=4e-3)
        assert np.all(setpoint[before] == 0.0)  # 0 N until the step, as recorded
        assert np.all(setpoint[window_t > 1e-3] == step.metrics.setpoint)
    for runs in ([trace], [trace, plots.traces_for('bench', s, T0_NS, steps)]):
        plots.plot_steps([runs], tmp_path / 'steps.svg')
        svg = (tmp_path / 'steps.svg').read_text()
        for label in ('setpoint, as recorded', 'settling time', '10 % and 90 % of the rise',
                      'settling band'):
            assert f'>{label}<' in svg or f'>{label} (' in svg, (len(runs), label)
    assert '>tension (bench)<' in svg and '<pattern' in svg  # the second run's band hatched


def test_two_runs_length_title_and_shading(tmp_path, paper_run):
    t, r, y = paper_run
    s1 = series(t, r, y, length=np.full(t.size, 0.1), length_referenced=np.zeros(t.size, bool))
    s2 = series(t, r, y, length=np.full(t.size, 0.1), length_referenced=t > 4.0)
    share = round(100 * np.mean(t <= 4.0))
    panels = [[plots.traces_for('PID', s1, T0_NS, []), plots.traces_for('FF-PID', s2, T0_NS, [])]]
    plots.plot_length(panels, tmp_path / 'length.svg')
    svg = (tmp_path / 'length.svg').read_text()
    assert f'>a: length unreferenced in all of PID, in {share}% of FF-PID<' in svg
    assert '<pattern' in svg  # hatched, not a second tint over the first
    assert '>length unreferenced (PID)<' in svg and '>length unreferenced (FF-PID)<' in svg
