"""The report as figures: tension, length and per-step plots, from `report`'s results.

Each figure is written as PNG, SVG or PDF, chosen by the file name's extension
(`FORMATS`), at the DPI asked for (it sets the size of a PNG and of the raster parts
of the others). matplotlib is imported, with the Agg backend, only when a figure is
drawn.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from .report import ActuatorSeries, setpoint_signal, StepResult

__all__ = [
    'DEFAULT_DPI',
    'FORMATS',
    'plot_length',
    'plot_steps',
    'plot_tension',
    'rise_points',
    'step_window',
    'Trace',
    'traces_for',
    'unreferenced_fraction',
]

PathLike = Union[str, 'os.PathLike[str]']

FORMATS = ('png', 'svg', 'pdf')
"""File formats a figure can be written in, by extension."""

DEFAULT_DPI = 110
"""Dots per inch of a figure unless asked otherwise (a 10 in wide PNG: 1100 pixels)."""

STEP_COLUMNS = 3
"""Panels per row of the step figure: one panel per actuator and setpoint."""


# ------------------------------------------------------------------------ traces


@dataclass
class Trace:
    """One actuator's signals of one run, ready to plot; t in s, length in m."""

    run: str
    actuator: str
    t: np.ndarray
    setpoint: np.ndarray
    tension: np.ndarray
    length: np.ndarray
    steps: List[StepResult] = field(default_factory=list)
    offset: float = 0.0
    """Subtracted from step times to place them on `t` (s)."""
    length_referenced: Optional[np.ndarray] = None
    """Whether each sample's length had a reference; None when the bag does not say."""


def traces_for(run: str, series: ActuatorSeries, t0_ns: int,
               steps: Sequence[StepResult], align_on_first_step: bool = False) -> Trace:
    """Make the trace of one actuator: measured samples, t since `t0_ns` (the steps' origin).

    With `align_on_first_step`, t = 0 at the first step, which lines two runs of the same
    protocol up in an overlay.
    """
    setpoint, _ = setpoint_signal(series)
    keep = series.measured & np.isfinite(series.tension)
    t = series.seconds(t0_ns)[keep]
    offset = steps[0].metrics.start_time if (align_on_first_step and steps) else 0.0
    referenced = (None if series.length_referenced is None
                  else series.length_referenced[keep])
    return Trace(run, series.name, t - offset, setpoint[keep], series.tension[keep],
                 series.length[keep], list(steps), offset, referenced)


# ------------------------------------------------------------------------ figures


def _check(path: PathLike, dpi: float) -> None:
    extension = os.path.splitext(os.fspath(path))[1].lstrip('.').lower()
    if extension not in FORMATS:
        raise ValueError(f'{path}: a figure is written as {", ".join(FORMATS)}, '
                         f'not {extension or "a file without extension"}')
    if not dpi > 0:
        raise ValueError(f'dpi must be positive, got {dpi}')


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _figure(n_panels: int, height: float = 2.6):
    plt = _pyplot()
    fig, axes = plt.subplots(max(n_panels, 1), 1, figsize=(10.0, 0.8 + height * n_panels),
                             squeeze=False, sharex=False)
    return plt, fig, [a[0] for a in axes]


# What a figure file would otherwise carry that is not its data: the date it was written
# (PDF `CreationDate`, SVG `Date`; matplotlib takes SOURCE_DATE_EPOCH for it when set)
# and, in SVG, ids hashed with a random salt. Without them the same bag gives the same
# file, byte for byte, in every format.
_NO_DATE = {'png': None, 'svg': {'Date': None}, 'pdf': {'CreationDate': None}}


def _save(plt, fig, path: PathLike, dpi: float, layout: bool = True) -> None:
    if layout:
        fig.tight_layout()
    extension = os.path.splitext(os.fspath(path))[1].lstrip('.').lower()
    # SVG text stays text (editable, searchable).
    with plt.rc_context({'svg.fonttype': 'none', 'pdf.fonttype': 42,
                         'svg.hashsalt': 'tendon_actuator'}):
        fig.savefig(path, dpi=dpi, metadata=_NO_DATE[extension])
    plt.close(fig)


_LEGEND = {'loc': 'center left', 'bbox_to_anchor': (1.01, 0.5), 'fontsize': 'small'}
_RUN_STYLE = ({'color': 'C0', 'linestyle': '-'}, {'color': 'C3', 'linestyle': '--'})
_SETPOINT_STYLE = ({'color': 'k', 'linestyle': '--'}, {'color': '0.5', 'linestyle': ':'})


def _shade(k: int) -> Dict[str, object]:
    """Return how run k shades a region: the first filled, the second hatched.

    So two overlapping regions stay apart instead of mixing into a third colour.
    """
    colour = _RUN_STYLE[k % 2]['color']
    if k % 2 == 0:
        return {'facecolor': colour, 'alpha': 0.15, 'linewidth': 0}
    return {'facecolor': 'none', 'edgecolor': colour, 'hatch': '///', 'alpha': 0.5,
            'linewidth': 0}


def _panel_title(panel: Sequence[Trace]) -> str:
    names = []
    for tr in panel:
        if tr.actuator not in names:
            names.append(tr.actuator)
    return ' | '.join(names)


def _time_label(panels: Sequence[Sequence[Trace]]) -> str:
    aligned = any(tr.offset for panel in panels for tr in panel)
    return 'time from the first step (s)' if aligned else 'time (s)'


def plot_tension(panels: Sequence[Sequence[Trace]], path: PathLike,
                 dpi: float = DEFAULT_DPI) -> None:
    """Plot tension against setpoint over time, one panel per actuator, runs overlaid."""
    _check(path, dpi)
    plt, fig, axes = _figure(len(panels))
    several = max((len(p) for p in panels), default=0) > 1
    for ax, panel in zip(axes, panels):
        for k, tr in enumerate(panel):
            suffix = f' ({tr.run})' if several else ''
            ax.plot(tr.t, tr.setpoint, label=f'setpoint{suffix}', linewidth=1.0,
                    **_SETPOINT_STYLE[k % 2])
            ax.plot(tr.t, tr.tension, label=f'tension{suffix}', linewidth=1.0,
                    **_RUN_STYLE[k % 2])
        ax.set_title(_panel_title(panel))
        ax.set_ylabel('tension (N)')
        ax.grid(True, alpha=0.3)
        ax.legend(**_LEGEND)
    axes[-1].set_xlabel(_time_label(panels))
    _save(plt, fig, path, dpi)


def _spans(t: np.ndarray, mask: np.ndarray) -> List[Tuple[float, float]]:
    """Time spans (start, end) over which `mask` holds, sample to sample."""
    spans = []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    for start, stop in zip(edges[::2], edges[1::2]):
        spans.append((float(t[start]), float(t[min(stop, t.size - 1)])))
    return spans


def unreferenced_fraction(trace: Trace) -> Optional[float]:
    """Fraction of the trace's samples whose length had no reference; None if unknown."""
    if trace.length_referenced is None or trace.length_referenced.size == 0:
        return None
    return float(np.mean(~trace.length_referenced))


def plot_length(panels: Sequence[Sequence[Trace]], path: PathLike,
                dpi: float = DEFAULT_DPI) -> None:
    """Plot the observed tendon length over time, one panel per actuator, runs overlaid.

    Where the state said the length had no reference (`length_referenced` false), the
    time is shaded and the panel's title says how much of the run it was: such a length
    is relative to wherever the spool happened to be, not to the tendon.
    """
    _check(path, dpi)
    plt, fig, axes = _figure(len(panels), 2.2)
    several = max((len(p) for p in panels), default=0) > 1
    for ax, panel in zip(axes, panels):
        notes = []
        for k, tr in enumerate(panel):
            ax.plot(tr.t, tr.length * 1e3, linewidth=1.0,
                    label=tr.run if several else 'tendon length', **_RUN_STYLE[k % 2])
            fraction = unreferenced_fraction(tr)
            if fraction:
                label = 'length unreferenced' + (f' ({tr.run})' if several else '')
                for start, end in _spans(tr.t, ~tr.length_referenced):
                    ax.axvspan(start, end, label=label, **_shade(k))
                    label = None
                if several:
                    notes.append(f'in {"all" if fraction == 1.0 else f"{fraction:.0%}"} of '
                                 f'{tr.run}')
                else:
                    notes.append('throughout' if fraction == 1.0
                                 else f'in {fraction:.0%} of the run')
        title = _panel_title(panel)
        if notes:
            title += ': length unreferenced ' + ', '.join(notes)
        ax.set_title(title)
        ax.set_ylabel('length (mm)')
        ax.grid(True, alpha=0.3)
        ax.legend(**_LEGEND)
    axes[-1].set_xlabel(_time_label(panels))
    _save(plt, fig, path, dpi)


def _step_cells(panels: Sequence[Sequence[Trace]]) -> List[Tuple[int, float]]:
    """(panel index, setpoint) of every panel of the step figure, in reading order."""
    cells = []
    for i, panel in enumerate(panels):
        cells += [(i, sp) for sp in sorted({round(s.metrics.setpoint, 1)
                                            for tr in panel for s in tr.steps})]
    return cells


def plot_steps(panels: Sequence[Sequence[Trace]], path: PathLike,
               dpi: float = DEFAULT_DPI) -> None:
    """Plot each step's response from the step on (paper Figs. 12-13), with its metrics.

    One panel per actuator and setpoint, runs overlaid (solid: the first, dashed: the
    second); repeated steps to one setpoint share its panel. In each panel: the setpoint
    (dotted), the settling band around the reached steady state (shaded), the 10 % and
    90 % points that bound the rise time (markers) and the settling time (vertical line).
    """
    _check(path, dpi)
    plt = _pyplot()
    cells = _step_cells(panels)
    columns = max(1, min(STEP_COLUMNS, len(cells)))
    # Each actuator starts a new row.
    positions: Dict[Tuple[int, float], Tuple[int, int]] = {}
    row = 0
    for i in range(len(panels)):
        mine = [c for c in cells if c[0] == i]
        for k, cell in enumerate(mine):
            positions[cell] = (row + k // columns, k % columns)
        row += math.ceil(len(mine) / columns)
    rows = max(row, 1)
    several = max((len(p) for p in panels), default=0) > 1
    runs = [tr.run for tr in max(panels, key=len)] if panels else []
    handles = _step_legend(runs if several else runs[:1], several)
    legend_columns = min(len(handles), 4 if columns > 1 else 2)
    legend_height = 0.25 + 0.22 * math.ceil(len(handles) / legend_columns)  # in
    height = 0.6 + 2.6 * rows + legend_height
    fig, grid = plt.subplots(rows, columns, figsize=(3.6 * columns + 0.6, height),
                             squeeze=False)
    used = set(positions.values())
    for r in range(rows):
        for c in range(columns):
            if (r, c) not in used:
                grid[r][c].set_visible(False)
    for (i, setpoint), (r, c) in positions.items():
        ax = grid[r][c]
        for k, tr in enumerate(panels[i]):
            mine = [s for s in tr.steps if round(s.metrics.setpoint, 1) == setpoint]
            for s in mine:
                _draw_step(ax, tr, s, k)
        ax.set_title(f'{_panel_title(panels[i])}: {setpoint:g} N', fontsize='medium')
        ax.grid(True, alpha=0.3)
        if c == 0:
            ax.set_ylabel('tension (N)')
        ax.set_xlabel('time from the step (s)')
    if not positions:
        grid[0][0].set_visible(True)
        grid[0][0].set_title('no step')
    fig.legend(handles=handles, loc='lower center', ncol=legend_columns, fontsize='small',
               frameon=False)
    fig.suptitle('Steps: rise 10-90 % (markers) and settling band (shaded) around the '
                 'reached steady state', fontsize='medium')
    fig.tight_layout(rect=(0, legend_height / height, 1, 1))
    _save(plt, fig, path, dpi, layout=False)


def _step_legend(runs: Sequence[str], several: bool) -> list:
    """Legend entries of the step figure: each run's tension and band, the marks."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    suffix = [f' ({run})' if several else '' for run in runs]
    handles = [Line2D([], [], linewidth=1.0, label=f'tension{suffix[k]}', **_RUN_STYLE[k % 2])
               for k in range(len(runs))]
    handles += [
        Line2D([], [], color='k', linestyle=':', linewidth=0.8, label='setpoint, as recorded'),
        Line2D([], [], linestyle='none', marker='o', markersize=4, markerfacecolor='none',
               color='k', label='10 % and 90 % of the rise'),
        Line2D([], [], color='k', linestyle='-.', linewidth=0.7, label='settling time'),
    ]
    handles += [Patch(label=f'settling band{suffix[k]}', **_shade(k))
                for k in range(len(runs))]
    return handles


def rise_points(step: StepResult) -> List[Tuple[float, float]]:
    """The 10 % and 90 % points of a step, (s from the step, N): the rise time between.

    Empty when the response never reached 90 % of the way to its steady state.
    """
    m = step.metrics
    if not (math.isfinite(m.delay) and math.isfinite(m.rise_time)):
        return []
    span = m.steady_state - m.initial
    return [(m.delay, m.initial + 0.1 * span), (m.delay + m.rise_time, m.initial + 0.9 * span)]


def step_window(tr: Trace, s: StepResult) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the step figure draws of one step: (s from the step, tension, setpoint).

    From 0.2 s before the step to the next change; the setpoint as recorded.
    """
    t_step = s.metrics.start_time - tr.offset
    sel = (tr.t >= t_step - 0.2) & (tr.t < s.end_time - tr.offset)
    return tr.t[sel] - t_step, tr.tension[sel], tr.setpoint[sel]


def _draw_step(ax, tr: Trace, s: StepResult, k: int) -> None:
    m = s.metrics
    t, tension, setpoint = step_window(tr, s)
    style = _RUN_STYLE[k % 2]
    colour = style['color']
    ax.plot(t, tension, color=colour, linewidth=1.0, linestyle=style['linestyle'])
    # The setpoint as the states recorded it, held from sample to sample: before the
    # step it was still the previous value.
    ax.plot(t, setpoint, drawstyle='steps-post', linewidth=0.8, linestyle=':',
            color='k' if k % 2 == 0 else '0.45')
    size = abs(m.steady_state - m.initial)
    if math.isfinite(m.steady_state) and math.isfinite(m.settling_band):
        half = m.settling_band * size
        ax.axhspan(m.steady_state - half, m.steady_state + half, **_shade(k))
    points = rise_points(s)
    if points:
        ax.plot([p[0] for p in points], [p[1] for p in points], linestyle='none',
                marker='o', markersize=4, markerfacecolor='none', color=colour)
    if math.isfinite(m.settling_time):
        ax.axvline(m.settling_time, color=colour, linestyle='-.', linewidth=0.7)
