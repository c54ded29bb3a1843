"""The report as figures: tension, length and per-step plots (PNG), from `report`'s results.

matplotlib is imported, with the Agg backend, only when a figure is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import os
from typing import List, Sequence, Union

import numpy as np

from .report import ActuatorSeries, setpoint_signal, StepResult

__all__ = [
    'plot_length',
    'plot_steps',
    'plot_tension',
    'Trace',
    'traces_for',
]

PathLike = Union[str, 'os.PathLike[str]']


# ------------------------------------------------------------------------ plots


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
    return Trace(run, series.name, t - offset, setpoint[keep], series.tension[keep],
                 series.length[keep], list(steps), offset)


def _figure(n_panels: int, height: float = 2.6):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(max(n_panels, 1), 1, figsize=(10.0, 0.8 + height * n_panels),
                             squeeze=False, sharex=False)
    return plt, fig, [a[0] for a in axes]


def _save(plt, fig, path: PathLike) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


_LEGEND = {'loc': 'center left', 'bbox_to_anchor': (1.01, 0.5), 'fontsize': 'small'}
_RUN_STYLE = ({'color': 'C0', 'linestyle': '-'}, {'color': 'C3', 'linestyle': '-'})
_SETPOINT_STYLE = ({'color': 'k', 'linestyle': '--'}, {'color': '0.5', 'linestyle': ':'})


def _panel_title(panel: Sequence[Trace]) -> str:
    names = []
    for tr in panel:
        if tr.actuator not in names:
            names.append(tr.actuator)
    return ' | '.join(names)


def _time_label(panels: Sequence[Sequence[Trace]]) -> str:
    aligned = any(tr.offset for panel in panels for tr in panel)
    return 'time from the first step (s)' if aligned else 'time (s)'


def plot_tension(panels: Sequence[Sequence[Trace]], path: PathLike) -> None:
    """Plot tension against setpoint over time, one panel per actuator, runs overlaid."""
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
    _save(plt, fig, path)


def plot_length(panels: Sequence[Sequence[Trace]], path: PathLike) -> None:
    """Plot the observed tendon length over time, one panel per actuator, runs overlaid."""
    plt, fig, axes = _figure(len(panels), 2.2)
    several = max((len(p) for p in panels), default=0) > 1
    for ax, panel in zip(axes, panels):
        for k, tr in enumerate(panel):
            ax.plot(tr.t, tr.length * 1e3, linewidth=1.0,
                    label=tr.run if several else 'tendon length', **_RUN_STYLE[k % 2])
        ax.set_title(_panel_title(panel))
        ax.set_ylabel('length (mm)')
        ax.grid(True, alpha=0.3)
        ax.legend(**_LEGEND)
    axes[-1].set_xlabel(_time_label(panels))
    _save(plt, fig, path)


def plot_steps(panels: Sequence[Sequence[Trace]], path: PathLike) -> None:
    """Plot each step's response from the step on, overlaid (paper Figs. 12-13)."""
    plt, fig, axes = _figure(len(panels))
    import matplotlib.cm as cm
    several = max((len(p) for p in panels), default=0) > 1
    for ax, panel in zip(axes, panels):
        setpoints = sorted({round(s.metrics.setpoint, 1) for tr in panel for s in tr.steps})
        colour = {sp: cm.viridis(i / max(len(setpoints) - 1, 1) * 0.9)
                  for i, sp in enumerate(setpoints)}
        for k, tr in enumerate(panel):
            labelled = set()
            for s in tr.steps:
                m = s.metrics
                t_step = m.start_time - tr.offset
                sel = (tr.t >= t_step - 0.2) & (tr.t <= s.end_time - tr.offset)
                key = round(m.setpoint, 1)
                label = None
                if key not in labelled:
                    labelled.add(key)
                    label = f'{m.setpoint:g} N' + (f' ({tr.run})' if several else '')
                ax.plot(tr.t[sel] - t_step, tr.tension[sel], color=colour[key],
                        linewidth=1.0, linestyle='-' if k == 0 else '--', label=label)
                ax.hlines(m.setpoint, -0.2, s.end_time - m.start_time, colors=colour[key],
                          linestyles=':', linewidth=0.8)
        ax.set_title(_panel_title(panel) + ': steps, from the step on')
        ax.set_ylabel('tension (N)')
        ax.grid(True, alpha=0.3)
        if setpoints:
            ax.legend(**_LEGEND)
    axes[-1].set_xlabel('time from the step (s)')
    _save(plt, fig, path)
