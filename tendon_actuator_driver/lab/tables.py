"""The report as text: aligned terminal tables, Markdown and CSV, from `report`'s results.

Pure (no rclpy, no matplotlib); the `analyze` and `experiment` executables print and
write these.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
import io
import math
import os
import textwrap
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .report import (PAPER_RISE_MS, PAPER_SSE_PCT, compare_steps, pair_actuators, pair_label,
                     StepPair, StepResult, SweepResult)

__all__ = [
    'comparison_table',
    'DEFINITIONS',
    'FOOTNOTE',
    'markdown_report',
    'RunReport',
    'step_table',
    'steps_csv',
    'summary_table',
    'sweep_table',
    'Table',
    'TERMINAL_WIDTH',
    'terminal_report',
]

_NONE = '–'

TERMINAL_WIDTH = 100
"""Columns the terminal report keeps within."""

_HEADER_LINES = 3


# ------------------------------------------------------------------------ tables


def _fmt(value: Optional[float], digits: int = 0, scale: float = 1.0) -> str:
    if value is None or not math.isfinite(value):
        return _NONE
    return f'{value * scale:.{digits}f}'


def _paper(table: Dict[float, Tuple[float, float]], setpoint: float, digits: int) -> str:
    ref = table.get(round(setpoint, 6))
    return _NONE if ref is None else f'{ref[0]:.{digits}f} / {ref[1]:.{digits}f}'


@dataclass
class Table:
    """A table of formatted cells, rendered as aligned text or Markdown."""

    headers: List[str]
    rows: List[List[str]]
    align: str = ''
    """One letter per column, 'l' or 'r'; default: first column left, others right."""
    keys: int = 0
    """Leading columns that name a row, repeated when the text is cut into blocks;
    default: the leading left-aligned ones."""

    def _align(self) -> str:
        return self.align or 'l' + 'r' * (len(self.headers) - 1)

    def text(self, width: Optional[int] = TERMINAL_WIDTH) -> str:
        """Render the table as aligned columns for the terminal, at most `width` wide.

        Headers wrap onto several lines at their spaces; a table still too wide is cut
        into blocks of columns, each repeating the leading left-aligned (key) columns.
        None: one line per row, however long.
        """
        align = self._align()
        if width is None:
            return self._block(list(range(len(self.headers))), align, None)
        keys = self.keys or max(len(align) - len(align.lstrip('l')), 1)
        blocks: List[List[int]] = []
        current = list(range(keys))
        for i in range(keys, len(self.headers)):
            trial = current + [i]
            if len(current) > keys and self._width(trial, width) > width:
                blocks.append(current)
                trial = list(range(keys)) + [i]
            current = trial
        blocks.append(current)
        return '\n\n'.join(self._block(b, align, width) for b in blocks)

    def _column_width(self, i: int, limit: Optional[int]) -> int:
        cells = max((len(r[i]) for r in self.rows), default=0)
        header = self.headers[i]
        if limit is None:
            return max(cells, len(header))
        # As narrow as the cells and the longest word allow, the header on 3 lines at most.
        width = max([cells] + [len(w) for w in header.split(' ')])
        while len(textwrap.wrap(header, width, break_on_hyphens=False)) > _HEADER_LINES:
            width += 1
        return width

    def _width(self, columns: List[int], limit: Optional[int]) -> int:
        return sum(self._column_width(i, limit) for i in columns) + 2 * (len(columns) - 1)

    def _block(self, columns: List[int], align: str, limit: Optional[int]) -> str:
        widths = [self._column_width(i, limit) for i in columns]
        wrapped = [textwrap.wrap(self.headers[i], w, break_on_hyphens=False) or ['']
                   for i, w in zip(columns, widths)]
        depth = max(len(h) for h in wrapped)
        # Headers sit on their last line, above the rule, as numbers sit on the right.
        header_lines = [[''] * (depth - len(h)) + h for h in wrapped]

        def line(row: List[str]) -> str:
            return '  '.join(c.ljust(w) if align[i] == 'l' else c.rjust(w)
                             for c, w, i in zip(row, widths, columns)).rstrip()
        head = [line([h[k] for h in header_lines]) for k in range(depth)]
        rule = '  '.join('-' * w for w in widths)
        return '\n'.join(head + [rule] + [line([r[i] for i in columns]) for r in self.rows])

    def markdown(self) -> str:
        """Render the table in GitHub-flavoured Markdown."""
        align = self._align()
        rule = ['---:' if a == 'r' else '---' for a in align]

        def line(cells: List[str]) -> str:
            return '| ' + ' | '.join(c.replace('|', '\\|') for c in cells) + ' |'
        return '\n'.join([line(self.headers), '| ' + ' | '.join(rule) + ' |']
                         + [line(r) for r in self.rows])


def _has_paper_setpoints(steps: Sequence[StepResult]) -> bool:
    return any(round(s.metrics.setpoint, 6) in PAPER_RISE_MS for s in steps)


def step_table(steps: Sequence[StepResult], paper: bool = True) -> Table:
    """One row per step: the paper's Tables 4-5 and more, for one run.

    With `paper`, and when some setpoint is one of the paper's, two columns give the
    paper's PID / FF-PID values for that setpoint.
    """
    with_paper = paper and _has_paper_setpoints(steps)
    headers = ['actuator', 'step', 'setpoint (N)', 'at (s)', 'rise (ms)', 'overshoot (%)',
               'settling (ms)', 'steady (N)', 'error (%)']
    if with_paper:
        headers += ['paper rise PID / FF-PID (ms)', 'paper error PID / FF-PID (%)']
    rows = []
    for s in steps:
        m = s.metrics
        row = [s.actuator, str(s.number), _fmt(m.setpoint, 1), _fmt(m.start_time, 2),
               _fmt(m.rise_time, 0, 1e3), _fmt(m.overshoot, 1, 100.0),
               _fmt(m.settling_time, 0, 1e3), _fmt(m.steady_state, 1),
               _fmt(m.steady_state_error, 2, 100.0)]
        if with_paper:
            row += [_paper(PAPER_RISE_MS, m.setpoint, 0), _paper(PAPER_SSE_PCT, m.setpoint, 1)]
        rows.append(row)
    return Table(headers, rows, keys=3)


_COMPARED = (
    ('rise (ms)', 'rise_time', 0, 1e3),
    ('overshoot (%)', 'overshoot', 1, 100.0),
    ('settling (ms)', 'settling_time', 0, 1e3),
    ('error (%)', 'steady_state_error', 2, 100.0),
)


def comparison_table(pairs: Sequence[StepPair], labels: Tuple[str, str],
                     paper: bool = True) -> Table:
    """One row per step, each metric for both runs side by side.

    With `paper`, and when some setpoint is one of the paper's, the paper's PID / FF-PID
    rise time and error for that setpoint follow each run's.
    """
    with_paper = paper and any(round(p.setpoint, 6) in PAPER_RISE_MS for p in pairs)
    headers = ['actuator', 'setpoint (N)']
    for name, attr, _, _ in _COMPARED:
        headers += [f'{name} {labels[0]}', f'{name} {labels[1]}']
        if with_paper and attr in _PAPER_COLUMNS:
            headers.append(f'{name} paper PID / FF-PID')
    rows = []
    for p in pairs:
        row = [p.actuator, _fmt(p.setpoint, 1)]
        for _, attr, digits, scale in _COMPARED:
            for side in (p.left, p.right):
                row.append(_NONE if side is None
                           else _fmt(getattr(side.metrics, attr), digits, scale))
            if with_paper and attr in _PAPER_COLUMNS:
                table, paper_digits = _PAPER_COLUMNS[attr]
                row.append(_paper(table, p.setpoint, paper_digits))
        rows.append(row)
    return Table(headers, rows, keys=2)


_PAPER_COLUMNS = {'rise_time': (PAPER_RISE_MS, 0), 'steady_state_error': (PAPER_SSE_PCT, 1)}


def _nan_stat(values: List[float], how) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(how(finite)) if finite else math.nan


def summary_table(runs: Sequence[Tuple[str, Sequence[StepResult]]]) -> Table:
    """Per actuator (and run, when there are several): mean and worst of each metric."""
    several = len(runs) > 1
    headers = ['actuator'] + (['run'] if several else []) + [
        'steps', 'mean rise (ms)', 'worst rise (ms)', 'worst overshoot (%)',
        'mean settling (ms)', 'mean error (%)', 'worst error (%)']
    rows = []
    names: List[str] = []
    for _, steps in runs:
        for s in steps:
            if s.actuator not in names:
                names.append(s.actuator)
    for name in names:
        for label, steps in runs:
            mine = [s.metrics for s in steps if s.actuator == name]
            if not mine:
                continue
            rise = [m.rise_time for m in mine]
            err = [m.steady_state_error for m in mine]
            rows.append([name] + ([label] if several else []) + [
                str(len(mine)), _fmt(_nan_stat(rise, np.mean), 0, 1e3),
                _fmt(_nan_stat(rise, max), 0, 1e3),
                _fmt(_nan_stat([m.overshoot for m in mine], max), 1, 100.0),
                _fmt(_nan_stat([m.settling_time for m in mine], np.mean), 0, 1e3),
                _fmt(_nan_stat(err, np.mean), 2, 100.0), _fmt(_nan_stat(err, max), 2, 100.0)])
    left = 2 if several else 1
    return Table(headers, rows, 'l' * left + 'r' * (len(headers) - left))


def sweep_table(sweeps: Sequence[Tuple[str, SweepResult]]) -> Table:
    """Open-loop sweeps: steady tension per duty, and the fitted Kff (paper Fig. 11)."""
    several = len(sweeps) > 1 and len({label for label, _ in sweeps}) > 1
    headers = ['actuator'] + (['run'] if several else []) + [
        'duty (%)', 'steady tension (N)', 'slope (N)', 'Kff (duty/N)', 'R^2']
    rows = []
    for label, s in sweeps:
        f = s.fit
        tail = [_fmt(f.slope, 1), f'{f.kff:.6f}' if math.isfinite(f.kff) else _NONE,
                f'{f.r_squared:.4f}']
        rows.append([s.actuator] + ([label] if several else []) + [
            ', '.join(f'{d * 100:.0f}' for d in f.duties),
            ', '.join(f'{x:.1f}' for x in f.tensions)] + tail)
    return Table(headers, rows, 'l' * (len(headers) - 3) + 'rrr')


def steps_csv(runs: Sequence[Tuple[str, Sequence[StepResult]]]) -> str:
    """Every step of every run, one row each, full precision, in SI-derived units.

    Long format (a `run` column), so one file holds one run or a comparison alike.
    Empty cells where a metric is undefined (NaN).
    """
    out = io.StringIO()
    w = csv.writer(out, lineterminator='\n')
    w.writerow(['run', 'actuator', 'step', 'setpoint_N', 'step_time_s', 'end_time_s',
                'initial_N', 'steady_state_N', 'steady_state_error_pct', 'rise_time_ms',
                'delay_ms', 'overshoot_pct', 'peak_N', 'settling_time_ms',
                'settling_band_pct', 'steady_window_start_s', 'steady_window_end_s',
                'paper_rise_pid_ms', 'paper_rise_ffpid_ms', 'paper_error_pid_pct',
                'paper_error_ffpid_pct'])

    def num(value: Optional[float], scale: float = 1.0) -> str:
        return '' if value is None or not math.isfinite(value) else f'{value * scale:.6g}'

    for label, steps in runs:
        for s in steps:
            m = s.metrics
            rise = PAPER_RISE_MS.get(round(m.setpoint, 6), (None, None))
            sse = PAPER_SSE_PCT.get(round(m.setpoint, 6), (None, None))
            w.writerow([label, s.actuator, s.number, num(m.setpoint), num(m.start_time),
                        num(s.end_time), num(m.initial), num(m.steady_state),
                        num(m.steady_state_error, 100.0), num(m.rise_time, 1e3),
                        num(m.delay, 1e3), num(m.overshoot, 100.0), num(m.peak),
                        num(m.settling_time, 1e3), num(m.settling_band, 100.0),
                        num(s.steady_window[0]), num(s.steady_window[1]),
                        num(rise[0]), num(rise[1]), num(sse[0]), num(sse[1])])
    return out.getvalue()


# ------------------------------------------------------------------------ reports


@dataclass
class RunReport:
    """What was found in one run (one bag): the input of the reports."""

    label: str
    source: str
    """One line on where the data came from (path, messages, duration)."""
    steps: Dict[str, List[StepResult]]
    """Per actuator, its steps."""
    sweeps: List[SweepResult] = field(default_factory=list)
    notes: List[str] = field(default_factory=list)

    def all_steps(self) -> List[StepResult]:
        return [s for steps in self.steps.values() for s in steps]


def _comparison(runs: Sequence[RunReport]) -> List[StepPair]:
    left, right = runs
    pairs: List[StepPair] = []
    for a, b in pair_actuators(list(left.steps), list(right.steps)):
        pairs += compare_steps(left.steps.get(a, []) if a else [],
                               right.steps.get(b, []) if b else [], pair_label(a, b))
    return pairs


def _summary_runs(runs: Sequence[RunReport]) -> List[Tuple[str, List[StepResult]]]:
    if len(runs) == 2:
        # Name paired actuators alike on both sides, so the summary lines them up.
        names = {}
        for a, b in pair_actuators(list(runs[0].steps), list(runs[1].steps)):
            label = pair_label(a, b)
            names[(0, a)] = names[(1, b)] = label
        return [(r.label, [StepResult(names.get((i, s.actuator), s.actuator), s.number,
                                      s.metrics, s.end_time, s.steady_window)
                           for s in r.all_steps()]) for i, r in enumerate(runs)]
    return [(r.label, r.all_steps()) for r in runs]


def _tables(runs: Sequence[RunReport], paper: bool) -> List[Tuple[str, Table]]:
    if not 1 <= len(runs) <= 2:
        raise ValueError('a report covers one run or compares two')
    tables = []
    if any(r.all_steps() for r in runs):
        if len(runs) == 1:
            tables.append(('Steps', step_table(runs[0].all_steps(), paper)))
        else:
            labels = (runs[0].label, runs[1].label)
            tables.append((f'Steps, {labels[0]} against {labels[1]}',
                           comparison_table(_comparison(runs), labels, paper)))
        tables.append(('Per actuator', summary_table(_summary_runs(runs))))
    sweeps = [(r.label, s) for r in runs for s in r.sweeps]
    if sweeps:
        tables.append(('Open-loop duty sweep', sweep_table(sweeps)))
    return tables


DEFINITIONS = (
    'Rise time: 10 % to 90 % of the step from the value before it to the steady state. '
    'Steady state: mean tension over the last 0.5 s before the next setpoint change (for '
    "the paper's protocol, 4.5-5.0 s: 2.5-3.0 s after the step at 2 s). Error: "
    '|steady state - setpoint| / setpoint. Overshoot: peak beyond the steady state, '
    'fraction of the step. Settling: from the step until tension stays within 5 % of the '
    'step around the steady state. Times from the state header stamps.')

FOOTNOTE = (
    'Rise time and overshoot are measured against the steady state the run reached, not '
    'against the setpoint: a run that settles 27 % below its setpoint has a short rise '
    'and little overshoot. Read them together with the error column.')
"""Said under every step table, terminal and Markdown alike."""

PAPER_SOURCE = ('Paper columns: Zhao et al. 2025, Table 4 (rise time) and Table 5 '
                '(steady-state error), bench, PID / FF-PID.')


def _with_paper(runs: Sequence[RunReport], paper: bool) -> bool:
    return paper and any(_has_paper_setpoints(r.all_steps()) for r in runs)


def terminal_report(runs: Sequence[RunReport], paper: bool = True,
                    width: Optional[int] = TERMINAL_WIDTH) -> str:
    """Render the report as plain text for the terminal, lines at most `width` long."""
    def wrap(text: str, indent: str = '') -> List[str]:
        if width is None:
            return [text]
        return textwrap.wrap(text, width, subsequent_indent=indent,
                             break_on_hyphens=False, break_long_words=False)

    out = []
    for r in runs:
        out += wrap(f'{r.label}: {r.source}', '  ')
    tables = _tables(runs, paper)
    for title, table in tables:
        out += ['', title, table.text(width)]
    if any(r.all_steps() for r in runs):
        out += [''] + wrap('* ' + FOOTNOTE, '  ')
        if _with_paper(runs, paper):
            out += wrap('* ' + PAPER_SOURCE, '  ')
    notes = [f'{r.label}: {n}' if len(runs) > 1 else n for r in runs for n in r.notes]
    if notes:
        out += ['']
        for n in notes:
            out += wrap(f'note: {n}', '  ')
    return '\n'.join(out) + '\n'


def markdown_report(runs: Sequence[RunReport], plots: Sequence[str] = (),
                    paper: bool = True) -> str:
    """Render the report as Markdown; `plots` are image file names beside it."""
    title = ('Step responses' if len(runs) == 1
             else f'Step responses: {runs[0].label} against {runs[1].label}')
    out = [f'# {title}', '']
    out += [f'- **{r.label}**: {r.source}' for r in runs]
    out += ['', DEFINITIONS]
    if _with_paper(runs, paper):
        out += ['', PAPER_SOURCE]
    for heading, table in _tables(runs, paper):
        out += ['', f'## {heading}', '', table.markdown()]
    if any(r.all_steps() for r in runs):
        out += ['', f'*{FOOTNOTE}*']
    notes = [f'{r.label}: {n}' if len(runs) > 1 else n for r in runs for n in r.notes]
    if notes:
        out += ['', '## Notes', ''] + [f'- {n}' for n in notes]
    if plots:
        out += ['', '## Plots', '']
        for p in plots:
            name, ext = os.path.splitext(os.path.basename(p))
            # A PDF is no image to a Markdown viewer: link it instead.
            out.append(f'[{name} (PDF)]({p})' if ext.lower() == '.pdf' else f'![{name}]({p})')
    return '\n'.join(out) + '\n'
