"""Dashboards for Foxglove and PlotJuggler: the layouts a user would otherwise build by hand.

    python -m tendon_actuator_driver.lab.dashboards [--config YAML | --actuators A ...]
            [--namespace NS] [--out DIR] [--name NAME]

Writes `foxglove_<name>.json`, a Foxglove layout (import it with Layouts > Import from
file), and `plotjuggler_<name>.xml`, a PlotJuggler layout (File > Load layout; it starts
the ROS 2 topic subscriber on the topics it plots). Per actuator: tension against its
setpoint and its commands, duty, tendon length; beside them the /diagnostics summary
and the selected status. The files shipped in `config/dashboards/` are this module's
output for `config/two_actuators.yaml` (biceps, triceps).

Foxglove names a field as `/topic.field`, PlotJuggler as `/topic/field`. Pure: json and
xml from the standard library, and yaml for `--config`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
from typing import Any, Dict, List, Optional, Sequence, Tuple
from xml.dom import minidom
import xml.etree.ElementTree as ElementTree

__all__ = ['foxglove_layout', 'plotjuggler_layout', 'plots', 'write_layouts']

DIAGNOSTICS = '/diagnostics'

# (panel title, [(topic relative to the actuator, field, label)]): what a panel plots.
_PANELS: Tuple[Tuple[str, Tuple[Tuple[str, str, str], ...]], ...] = (
    ('tension (N)', (('state', 'tension', 'tension'),
                     ('state', 'tension_setpoint', 'setpoint'),
                     ('tension_command', 'data', 'command'))),
    ('duty (fraction)', (('state', 'duty', 'duty'),)),
    ('tendon length (m)', (('state', 'tendon_length', 'length'),)),
)
_COLOURS = ('#1f77b4', '#d62728', '#7f7f7f')


def _topic(namespace: str, actuator: str, leaf: str) -> str:
    return '/' + '/'.join(p for p in (namespace.strip('/'), actuator, leaf) if p)


def plots(actuators: Sequence[str], namespace: str = ''
          ) -> List[Tuple[str, str, List[Tuple[str, str, str]]]]:
    """(actuator, panel title, [(topic, field, label)]) of every plot, in order."""
    return [(a, title, [(_topic(namespace, a, leaf), f, label) for leaf, f, label in curves])
            for a in actuators for title, curves in _PANELS]


def _split(ids: List[Any], direction: str) -> Any:
    """A mosaic tree of equal parts from panel ids (Foxglove's layout tree)."""
    if len(ids) == 1:
        return ids[0]
    return {'first': ids[0], 'second': _split(ids[1:], direction), 'direction': direction,
            'splitPercentage': round(100.0 / len(ids), 2)}


def foxglove_layout(actuators: Sequence[str], namespace: str = '') -> Dict[str, Any]:
    """A Foxglove layout: a tab per actuator (three plots), diagnostics beside them."""
    config: Dict[str, Any] = {}
    tabs = []
    for actuator in actuators:
        ids = []
        for a, title, curves in plots([actuator], namespace):
            panel = f'Plot!{a.lower()}{len(ids)}'
            config[panel] = {
                'foxglovePanelTitle': f'{a}: {title}',
                'paths': [{'value': f'{topic}.{field}', 'label': label, 'enabled': True,
                           'timestampMethod': 'receiveTime', 'color': colour}
                          for (topic, field, label), colour in zip(curves, _COLOURS)],
                'showXAxisLabels': True, 'showYAxisLabels': True, 'showLegend': True,
                'legendDisplay': 'floating', 'showPlotValuesInLegend': True,
                'isSynced': True, 'xAxisVal': 'timestamp', 'followingViewWidth': 10,
            }
            ids.append(panel)
        tabs.append({'title': actuator, 'layout': _split(ids, 'column')})
    config['Tab!actuators'] = {'activeTabIdx': 0, 'tabs': tabs}
    config['DiagnosticSummary!diagnostics'] = {
        'minLevel': 0, 'pinnedIds': [], 'hardwareIdFilter': '', 'topicToRender': DIAGNOSTICS,
        'sortByLevel': True}
    config['DiagnosticStatusPanel!diagnostics'] = {
        'topicToRender': DIAGNOSTICS, 'collapsedSections': [], 'selectedHardwareId': ''}
    return {
        'configById': config,
        'globalVariables': {},
        'userNodes': {},
        'playbackConfig': {'speed': 1.0},
        'layout': {
            'first': 'Tab!actuators',
            'second': _split(['DiagnosticSummary!diagnostics',
                              'DiagnosticStatusPanel!diagnostics'], 'column'),
            'direction': 'row', 'splitPercentage': 70},
    }


def plotjuggler_layout(actuators: Sequence[str], namespace: str = '') -> str:
    """A PlotJuggler layout: a tab per actuator (three plots over each other)."""
    root = ElementTree.Element('root')
    tabbed = ElementTree.SubElement(root, 'tabbed_widget', parent='main_window',
                                    name='Main Window')
    topics: List[str] = []
    for actuator in actuators:
        tab = ElementTree.SubElement(tabbed, 'Tab', tab_name=actuator, containers='1')
        rows = plots([actuator], namespace)
        splitter = ElementTree.SubElement(
            ElementTree.SubElement(tab, 'Container'), 'DockSplitter', orientation='-',
            count=str(len(rows)), sizes=';'.join([f'{1 / len(rows):.6f}'] * len(rows)))
        for _, title, curves in rows:
            area = ElementTree.SubElement(splitter, 'DockArea', name=title)
            plot = ElementTree.SubElement(area, 'plot', mode='TimeSeries', style='Lines',
                                          flip_x='false', flip_y='false')
            ElementTree.SubElement(plot, 'range', left='0', right='10', bottom='0', top='1')
            ElementTree.SubElement(plot, 'limitY')
            for (topic, field, _), colour in zip(curves, _COLOURS):
                ElementTree.SubElement(plot, 'curve', name=f'{topic}/{field}', color=colour)
                if topic not in topics:
                    topics.append(topic)
    ElementTree.SubElement(tabbed, 'currentTabIndex', index='0')
    ElementTree.SubElement(root, 'use_relative_time_offset', enabled='1')
    plugin = ElementTree.SubElement(ElementTree.SubElement(root, 'Plugins'), 'plugin',
                                    ID='ROS2 Topic Subscriber')
    ElementTree.SubElement(plugin, 'use_header_stamp', value='false')
    ElementTree.SubElement(plugin, 'selected_topics', value=';'.join(topics))
    ElementTree.SubElement(root, 'previouslyLoaded_Streamer', name='ROS2 Topic Subscriber')
    ElementTree.SubElement(root, 'customMathEquations')
    ElementTree.SubElement(root, 'snippets')
    text = minidom.parseString(ElementTree.tostring(root, encoding='unicode')).toprettyxml(
        indent=' ', encoding='UTF-8').decode()
    return text.replace('<?xml version="1.0" encoding="UTF-8"?>',
                        "<?xml version='1.0' encoding='UTF-8'?>", 1)


def write_layouts(out: Path, name: str, actuators: Sequence[str],
                  namespace: str = '') -> List[Path]:
    """Write both layouts into `out`; their paths."""
    out.mkdir(parents=True, exist_ok=True)
    foxglove = out / f'foxglove_{name}.json'
    foxglove.write_text(json.dumps(foxglove_layout(actuators, namespace), indent=2) + '\n',
                        encoding='utf-8')
    plotjuggler = out / f'plotjuggler_{name}.xml'
    plotjuggler.write_text(plotjuggler_layout(actuators, namespace), encoding='utf-8')
    return [foxglove, plotjuggler]


def actuators_of(config: Path) -> List[str]:
    """The `actuators` of a parameters file (the first node section that names them)."""
    import yaml
    try:
        document = yaml.safe_load(config.read_text(encoding='utf-8'))
        for section in (document or {}).values():
            names = (section or {}).get('ros__parameters', {}).get('actuators')
            if names:
                return [str(n) for n in names]
    except (OSError, yaml.YAMLError, AttributeError) as e:
        raise ValueError(f'{config}: not a parameters file ({str(e).splitlines()[0]})') \
            from None
    raise ValueError(f'{config}: names no actuators')


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog='dashboards', description='Write a Foxglove and a PlotJuggler layout for the '
        'actuators of a configuration.')
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument('--config', type=Path, help='a parameters file (its `actuators`)')
    which.add_argument('--actuators', nargs='+', metavar='A', help='actuator names')
    parser.add_argument('--namespace', default='', help="the node's namespace (default: /)")
    parser.add_argument('--out', type=Path, default=Path('.'), help='directory (default: .)')
    parser.add_argument('--name', help='file name part (default: the config file name)')
    options = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    try:
        actuators = options.actuators or actuators_of(options.config)
    except ValueError as e:
        print(f'dashboards: {e}', file=sys.stderr)
        return 2
    name = options.name or (options.config.stem if options.config else 'actuators')
    for path in write_layouts(options.out, name, actuators, options.namespace):
        print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
