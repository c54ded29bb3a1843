"""`ros2 run tendon_actuator analyze BAG [BAG2]`: step-response tables and plots from bags.

    analyze BAG [BAG2] [--out DIR] [--actuator A] [--format md|csv|both]
            [--labels L1 L2] [--steady-window START END] [--setpoint auto|state|command]
            [--plot-format png|svg|pdf] [--dpi DPI]

Reads a rosbag2 MCAP bag, ours (`recorder`, `experiment --record`) or one from
`ros2 bag record -s mcap` of the same topics: a bag directory (metadata.yaml and its
.mcap files) or a single .mcap file. Every topic of type tendon_actuator_msgs/msg/
ActuatorState is one actuator, named by its topic without `/state`; its sibling
`tension_command` topic is read too. Finds each setpoint step and reports rise time,
overshoot, settling time and steady-state error per step and per actuator, like the
paper's Tables 4-5, plus the feedforward fit of any open-loop duty sweep. Prints the
tables and writes report.md and/or report.csv and the plots tension.png (tension
against setpoint), steps.png (each step from its start, with its rise and settling
marked) and length.png (tendon length), or .svg/.pdf with --plot-format, into --out.
With two bags: one comparison table, BAG against BAG2, and overlaid plots.

Files are read with `mcap_salvage`: a damaged or cut file costs only its chunks that do
not read back, and the report says which were left out. Messages are decoded with the
installed message classes (rclpy.serialization); the pure work is in
tendon_actuator_driver.lab.report. Exit status: 0 on a report, 1 when
no step or sweep was found, 2 when a bag cannot be read.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import importlib
from pathlib import Path
import sys
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np
import yaml

from . import plots, report, tables
from .mcap_salvage import McapContents, read_mcap

STATE_TYPE = 'tendon_actuator_msgs/msg/ActuatorState'
COMMAND_TYPE = 'std_msgs/msg/Float64'
COMMAND_NAME = 'tension_command'


class BagError(Exception):
    """A bag that cannot be read: missing, not MCAP, no actuator state in it."""


@dataclass
class BagData:
    """What `read_bag` found in a bag: topics, counts, and each actuator's samples."""

    path: Path
    files: List[Path]
    topics: Dict[str, str]
    """Topic name -> type name, for every channel in the files."""
    message_counts: Dict[str, int]
    """Messages read per topic."""
    series: Dict[str, report.ActuatorSeries]
    """Actuator name (state topic without '/state') -> its samples."""
    start_ns: int = 0
    """Earliest log time (ns)."""
    end_ns: int = 0
    """Latest log time (ns)."""
    damage: List[str] = field(default_factory=list)
    """What was left out of files cut short (a recording killed) or damaged, one line each."""
    undecodable: Dict[str, int] = field(default_factory=dict)
    """Messages per topic whose bytes did not deserialize, left out."""


def bag_files(path: Path) -> List[Path]:
    """Return the MCAP files of a bag directory (in metadata order), or the file itself."""
    if path.is_file():
        if path.name == 'metadata.yaml':
            return bag_files(path.parent)
        return [path]
    if not path.is_dir():
        raise BagError(f'{path}: no such bag directory or file')
    metadata = path / 'metadata.yaml'
    if metadata.exists():
        try:
            info = yaml.safe_load(metadata.read_text(encoding='utf-8'))
            info = info['rosbag2_bagfile_information']
            storage = info.get('storage_identifier', 'mcap')
            files = [path / f for f in info.get('relative_file_paths') or []]
        except (yaml.YAMLError, OSError, ValueError, KeyError, TypeError,
                AttributeError) as e:
            reason = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise BagError(f'{metadata}: not rosbag2 metadata ({reason})') from None
        if storage != 'mcap':
            raise BagError(f'{path}: storage {storage!r}; only MCAP bags are read '
                           '(record with `ros2 bag record -s mcap`, or convert the bag)')
        files = [f for f in files if f.is_file()] or sorted(path.glob('*.mcap'))
    else:
        files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagError(f'{path}: no .mcap file in the bag directory')
    return files


def _metadata(path: Path) -> Dict[str, Any]:
    """rosbag2_bagfile_information of a bag directory's metadata.yaml ({} without one)."""
    metadata = (path.parent if path.is_file() else path) / 'metadata.yaml'
    if not metadata.exists():
        return {}
    try:
        info = yaml.safe_load(metadata.read_text(encoding='utf-8'))
        info = info['rosbag2_bagfile_information']
        return info if isinstance(info, dict) else {}
    except (yaml.YAMLError, OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def _metadata_topics(path: Path) -> Dict[str, Tuple[str, int]]:
    """Topic -> (type, message count) from a bag directory's metadata.yaml."""
    try:
        return {t['topic_metadata']['name']: (t['topic_metadata']['type'],
                                              int(t.get('message_count', 0)))
                for t in _metadata(path).get('topics_with_message_count') or []}
    except (KeyError, TypeError, ValueError, AttributeError):
        return {}


def metadata_types(path: Path) -> Dict[str, str]:
    """Topic -> type from a bag directory's metadata.yaml (empty without one)."""
    return {topic: type_name for topic, (type_name, _) in _metadata_topics(path).items()}


def _read_file(path: Path) -> McapContents:
    """Every intact record of one MCAP file (`mcap_salvage`); BagError if it is not MCAP."""
    try:
        return read_mcap(path)
    except OSError as e:
        raise BagError(f'{path}: cannot be read ({e.strerror or e})') from None
    except ValueError:
        with open(path, 'rb') as stream:
            empty = not stream.read(1)
        what = 'empty' if empty else 'it does not begin with the MCAP magic'
        raise BagError(f'{path}: not an MCAP file ({what})') from None


def _seconds(ns: Optional[int], origin: Optional[int]) -> str:
    return f'{(ns - origin) * 1e-9:.2f} s' if ns is not None and origin is not None else '?'


def _damage_notes(path: Path, contents: McapContents, origin: Optional[int]) -> List[str]:
    """One line per part of a file left out: where, when, how many messages, why."""
    notes = []
    topic_of = {c.id: c.topic for c in contents.channels.values()}
    for part in contents.skipped:
        if part.start_ns is not None:  # from the summary's chunk index
            when = f'log time {_seconds(part.start_ns, origin)} to {_seconds(part.end_ns, origin)}'
        else:
            before = part.messages_before or 0
            after = contents.messages[before].log_time if before < len(contents.messages) \
                else None
            last = contents.messages[before - 1].log_time if before else None
            when = (f'after log time {_seconds(last, origin)}' if after is None else
                    f'between log times {_seconds(last, origin)} and {_seconds(after, origin)}')
        held = ''
        if part.messages:
            per_topic = ', '.join(f'{topic_of.get(c, f"channel {c}")}: {n}'
                                  for c, n in sorted(part.messages.items()))
            held = f', {sum(part.messages.values())} messages ({per_topic})'
        what = 'cut short' if part.reason == 'cut short' else f'damaged ({part.reason})'
        notes.append(f'{path}: {part.length} bytes at byte {part.offset} ({when}{held}) '
                     f'{what}, left out; every intact chunk before and after it was read')
    return notes


def _no_state_message(path: Path, files: List[Path], contents: List[McapContents],
                      topics: Dict[str, str], counts: Dict[str, int]) -> str:
    """Why a bag gave no actuator state, as exactly as the files and metadata.yaml tell."""
    empty = sorted(t for t, ty in topics.items() if ty == STATE_TYPE and not counts.get(t))
    if empty:
        return (f'{path}: topic{"s" if len(empty) > 1 else ""} {", ".join(empty)} '
                f'(type {STATE_TYPE}) {"have" if len(empty) > 1 else "has"} no messages')
    if not any(c.messages for c in contents) and not all(c.complete for c in contents):
        claimed = _metadata(path).get('message_count')
        listed = _metadata_topics(path)
        cut = ', '.join(f'{f.name} ({c.size} bytes)' for f, c in zip(files, contents))
        said = ''
        if claimed:
            said = f'; metadata.yaml says {claimed} messages'
            if listed:
                said += f' ({", ".join(f"{t}: {n}" for t, (_, n) in listed.items())})'
        return (f'{path}: the MCAP file is cut short or damaged, no message in it is intact: '
                f'{cut}{said}')
    return (f'{path}: no topic of type {STATE_TYPE} '
            f'(topics: {", ".join(sorted(topics)) or "none"})')


def _message_class(type_name: str):
    package, kind, name = type_name.split('/')
    try:
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ImportError, AttributeError) as e:
        raise BagError(f'message type {type_name} is not installed for Python ({e}); '
                       'source the workspace that builds it') from None


def actuator_name(state_topic: str) -> str:
    """'/arm/biceps/state' -> 'arm/biceps'."""
    name = state_topic[:-len('/state')] if state_topic.endswith('/state') else state_topic
    return name.strip('/') or state_topic


def series_from_states(name: str, states: Sequence[Any], log_ns: Optional[Iterable[int]] = None,
                       topic: str = '', command_log_ns: Iterable[int] = (),
                       command: Iterable[float] = ()) -> report.ActuatorSeries:
    """Make an ActuatorSeries from ActuatorState messages (as decoded or as received)."""
    return report.ActuatorSeries(
        name=name,
        stamp_ns=np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                           for m in states], dtype=np.int64),
        tension=[m.tension for m in states],
        setpoint=[m.tension_setpoint for m in states],
        length=[m.tendon_length for m in states],
        duty=[m.duty for m in states],
        mode=[m.mode for m in states],
        measured=[m.measured for m in states],
        topic=topic,
        log_ns=None if log_ns is None else np.fromiter(log_ns, np.int64),
        command_log_ns=np.fromiter(command_log_ns, np.int64),
        command=np.fromiter(command, float),
        length_referenced=[m.length_referenced for m in states])


def read_bag(path, actuators: Sequence[str] = ()) -> BagData:
    """Read every actuator state and tension command of a bag.

    :param actuators: keep only these actuators (by name, or by the message's `name`
        field); empty: all of them.
    """
    path = Path(path)
    files = bag_files(path)
    # A channel without a schema is typed by metadata.yaml, as rosbag2 itself does.
    known = metadata_types(path) if path.is_dir() or path.name == 'metadata.yaml' else {}
    topics: Dict[str, str] = {}
    counts: Dict[str, int] = {}
    raw: Dict[str, List[Tuple[int, bytes]]] = {}
    damage: List[str] = []
    undecodable: Dict[str, int] = {}
    contents = [_read_file(f) for f in files]
    times = [m.log_time for c in contents for m in c.messages]
    start, end = (min(times), max(times)) if times else (None, None)
    for f, found in zip(files, contents):
        for channel in found.channels.values():
            schema = found.schemas.get(channel.schema_id)
            type_name = schema.name if schema is not None and schema.name else \
                known.get(channel.topic, '')
            topics.setdefault(channel.topic, type_name)
            counts.setdefault(channel.topic, 0)
        orphans = 0
        for message in found.messages:
            channel = found.channels.get(message.channel_id)
            if channel is None:
                orphans += 1
                continue
            counts[channel.topic] += 1
            if topics[channel.topic] in (STATE_TYPE, COMMAND_TYPE):
                raw.setdefault(channel.topic, []).append((message.log_time, message.data))
        damage += _damage_notes(f, found, start)
        if orphans:
            damage.append(f'{f}: {orphans} intact messages of channels whose definition was '
                          'in a damaged part, left out')
    state_topics = [t for t, ty in topics.items() if ty == STATE_TYPE and counts[t]]
    if not state_topics:
        raise BagError(_no_state_message(path, files, contents, topics, counts))
    damage += [f'{t}: no messages' for t, ty in sorted(topics.items())
               if ty == STATE_TYPE and not counts[t]]
    state_cls = _message_class(STATE_TYPE)
    command_cls = _message_class(COMMAND_TYPE)
    series: Dict[str, report.ActuatorSeries] = {}
    for topic in sorted(state_topics):
        name = actuator_name(topic)
        rows, msgs = _decode(sorted(raw.get(topic, []), key=lambda r: r[0]), state_cls,
                             topic, undecodable)
        if actuators and name not in actuators and not any(m.name in actuators
                                                           for m in msgs[:1]):
            continue
        command_topic = topic.rsplit('/', 1)[0] + '/' + COMMAND_NAME
        commands, command_msgs = _decode(
            sorted(raw.get(command_topic, []), key=lambda r: r[0])
            if topics.get(command_topic) == COMMAND_TYPE else [], command_cls,
            command_topic, undecodable)
        series[name] = series_from_states(
            name, msgs, [t for t, _ in rows], topic, [t for t, _ in commands],
            [m.data for m in command_msgs])
    return BagData(path, files, topics, counts, series, start or 0, end or 0, damage,
                   undecodable)


def _decode(rows: List[Tuple[int, bytes]], cls: Any, topic: str, undecodable: Dict[str, int]
            ) -> Tuple[List[Tuple[int, bytes]], List[Any]]:
    """Deserialize (log time, CDR) rows; rows that do not decode are left out and counted."""
    from rclpy.serialization import deserialize_message
    kept, messages = [], []
    for row in rows:
        try:
            messages.append(deserialize_message(row[1], cls))
        except (RuntimeError, ValueError, TypeError, OverflowError, MemoryError):
            undecodable[topic] = undecodable.get(topic, 0) + 1
            continue
        kept.append(row)
    return kept, messages


def _origin(bag: BagData) -> int:
    stamps = [s.stamp_ns[s.measured] for s in bag.series.values() if s.measured.any()]
    return int(min(int(x.min()) for x in stamps)) if stamps else bag.start_ns


def run_report(bag: BagData, label: str, options: argparse.Namespace) -> tables.RunReport:
    """Find the steps and sweeps of every actuator of one bag."""
    t0 = _origin(bag)
    steps: Dict[str, List[report.StepResult]] = {}
    sweeps: List[report.SweepResult] = []
    notes: List[str] = []
    for name, s in bag.series.items():
        found = report.analyze_steps(
            s, t0, steady_window=tuple(options.steady_window) if options.steady_window
            else None, min_change=options.min_step, include_release=options.include_release,
            settling_band=options.band, smooth=options.smooth,
            setpoint_source=options.setpoint)
        steps[name] = found.steps
        notes += found.skipped
        if found.setpoint_source == 'command':
            notes.append(f'{name}: setpoint taken from the {COMMAND_NAME} topic')
        sweep = report.analyze_sweep(s)
        if sweep is not None:
            sweeps.append(sweep)
        if not s.measured.any():
            notes.append(f'{name}: no measured sample')
        elif s.length_referenced is not None:
            unreferenced = float(np.mean(~s.length_referenced[s.measured]))
            if unreferenced:
                notes.append(f'{name}: tendon length unreferenced in '
                             + ('every sample' if unreferenced == 1.0
                                else f'{unreferenced:.0%} of the samples')
                             + ' (relative to where the spool was, not to the tendon)')
    notes += bag.damage
    notes += [f'{topic}: {n} messages that do not deserialize, left out'
              for topic, n in bag.undecodable.items()]
    duration = (bag.end_ns - bag.start_ns) * 1e-9
    n_state = sum(len(s) for s in bag.series.values())
    source = (f'`{bag.path}`: {duration:.1f} s, {n_state} state messages of '
              f'{len(bag.series)} actuator(s) ({", ".join(bag.series)})')
    return tables.RunReport(label, source, steps, sweeps, notes)


def _labels(paths: Sequence[Path], given: Optional[Sequence[str]]) -> List[str]:
    if given:
        return list(given)
    labels = [p.stem if p.is_file() else p.name for p in paths]
    if len(labels) == 2 and labels[0] == labels[1]:
        labels = [f'{labels[0]} (1)', f'{labels[1]} (2)']
    return labels


def _panels(bags: Sequence[BagData], runs: Sequence[tables.RunReport]
            ) -> List[List[plots.Trace]]:
    if len(bags) == 1:
        t0 = _origin(bags[0])
        return [[plots.traces_for(runs[0].label, s, t0, runs[0].steps.get(n, []))]
                for n, s in bags[0].series.items()]
    panels = []
    for a, b in report.pair_actuators(list(bags[0].series), list(bags[1].series)):
        panel = []
        for bag, run, name in ((bags[0], runs[0], a), (bags[1], runs[1], b)):
            if name is not None:
                panel.append(plots.traces_for(run.label, bag.series[name], _origin(bag),
                                              run.steps.get(name, []),
                                              align_on_first_step=True))
        panels.append(panel)
    return panels


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='analyze', description='Step-response tables and plots from rosbag2 MCAP bags '
        '(as the recorder or experiment --record writes them; no node needed).',
        epilog='examples: ros2 run tendon_actuator analyze bags/paper_sim --out '
               'reports/paper_sim; analyze bags/pid bags/ffpid --labels PID FF-PID')
    parser.add_argument('bag', type=Path, metavar='BAG', help='bag directory or .mcap file')
    parser.add_argument('bag2', type=Path, nargs='?', metavar='BAG2',
                        help='a second bag: one comparison table, BAG against BAG2')
    parser.add_argument('--out', type=Path, metavar='DIR',
                        help='directory for report.md, report.csv and the plots '
                             '(default: ./<bag>_report or ./<bag>_vs_<bag2>)')
    parser.add_argument('--actuator', action='append', default=[], metavar='A',
                        help='analyze only this actuator; repeat for more (default: all)')
    parser.add_argument('--format', choices=('md', 'csv', 'both'), default='both',
                        help='report file(s) to write (default: both)')
    parser.add_argument('--labels', nargs='+', metavar='LABEL',
                        help='names of the runs in the tables (default: bag names)')
    parser.add_argument('--steady-window', nargs=2, type=float, metavar=('START', 'END'),
                        help='steady-state window relative to each step (s); default: the '
                             "last 0.5 s before the next change (paper's protocol: 2.5 3.0)")
    parser.add_argument('--setpoint', choices=('auto', 'state', 'command'), default='auto',
                        help="setpoint from the state's tension_setpoint or the "
                             'tension_command topic (default: auto, the state if it has one)')
    parser.add_argument('--min-step', type=float, default=1.0, metavar='N',
                        help='smallest setpoint change that counts as a step (N; default 1)')
    parser.add_argument('--band', type=float, default=0.05, metavar='F',
                        help='settling band, fraction of the step (default 0.05)')
    parser.add_argument('--smooth', type=float, default=0.0, metavar='S',
                        help='moving average on tension before the metrics (s; default 0: '
                             'none)')
    parser.add_argument('--include-release', action='store_true',
                        help='also report the steps back to 0 N')
    parser.add_argument('--no-plots', action='store_true', help='write no figure')
    parser.add_argument('--plot-format', choices=plots.FORMATS, default='png',
                        help='file format of the figures (default: png)')
    parser.add_argument('--dpi', type=float, default=plots.DEFAULT_DPI, metavar='DPI',
                        help='dots per inch of the figures: a PNG\'s resolution, the raster'
                             f' parts of SVG and PDF (default: {plots.DEFAULT_DPI})')
    parser.add_argument('--no-paper', action='store_true',
                        help="leave out the paper's Table 4-5 values")
    options = parser.parse_args(list(argv))
    options.bags = [options.bag] + ([options.bag2] if options.bag2 is not None else [])
    if options.labels and len(options.labels) != len(options.bags):
        parser.error('give one label per bag')
    if options.steady_window and options.steady_window[0] >= options.steady_window[1]:
        parser.error('--steady-window START must be before END')
    if not 10 <= options.dpi <= 2400:
        parser.error(f'--dpi must be between 10 and 2400, got {options.dpi:g}')
    return options


def main(argv: Optional[List[str]] = None) -> int:
    from rclpy.utilities import remove_ros_args
    argv = list(sys.argv if argv is None else argv)
    options = parse_args(remove_ros_args(argv)[1:])
    try:
        bags = [read_bag(p, options.actuator) for p in options.bags]
    except BagError as e:
        print(f'analyze: {e}', file=sys.stderr)
        return 2
    for bag in bags:
        if not bag.series:
            present = [actuator_name(t) for t, ty in bag.topics.items() if ty == STATE_TYPE]
            print(f'analyze: {bag.path}: no actuator named {" ".join(options.actuator)} '
                  f'(the bag has {", ".join(present)})', file=sys.stderr)
            return 2
    labels = _labels(options.bags, options.labels)
    runs = [run_report(b, lab, options) for b, lab in zip(bags, labels)]
    out = options.out or Path(f'{labels[0]}_report' if len(labels) == 1
                              else f'{labels[0]}_vs_{labels[1]}'.replace(' ', '_'))
    out.mkdir(parents=True, exist_ok=True)
    paper = not options.no_paper
    figures: List[str] = []
    if not options.no_plots:
        panels = _panels(bags, runs)
        for name, plot in (('tension', plots.plot_tension),
                           ('steps', plots.plot_steps),
                           ('length', plots.plot_length)):
            if name == 'steps' and not any(r.all_steps() for r in runs):
                continue
            file_name = f'{name}.{options.plot_format}'
            plot(panels, out / file_name, dpi=options.dpi)
            figures.append(file_name)
    written = []
    if options.format in ('md', 'both'):
        (out / 'report.md').write_text(tables.markdown_report(runs, figures, paper),
                                       encoding='utf-8')
        written.append('report.md')
    if options.format in ('csv', 'both'):
        (out / 'report.csv').write_text(tables.steps_csv([(r.label, r.all_steps())
                                                          for r in runs]), encoding='utf-8')
        written.append('report.csv')
    sys.stdout.write(tables.terminal_report(runs, paper))
    print(f'\nwrote {", ".join(written + figures)} into {out}')
    if not any(r.all_steps() or r.sweeps for r in runs):
        print('analyze: no tension step and no open-loop sweep found '
              f'(smallest step counted: {options.min_step:g} N)', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
