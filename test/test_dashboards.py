"""The shipped Foxglove and PlotJuggler layouts name only topics and fields that exist.

The layout files in config/dashboards/ are parsed as each tool reads them (Foxglove's
layout JSON: `configById`, the mosaic `layout` tree, Plot `paths` as `/topic.field`;
PlotJuggler's XML: `curve` names as `/topic/field`, the ROS 2 subscriber's
`selected_topics`), and every topic must be one the node publishes for an actuator of
config/two_actuators.yaml (`/<a>/state`, `/<a>/tension_command`) or `/diagnostics`, every
field a numeric field of that topic's message as the repository's .msg files (and the
installed std_msgs) define it. Pure: no rclpy.
"""

from __future__ import annotations

import json
from pathlib import Path
import re
from typing import Dict, List, Set, Tuple
import xml.etree.ElementTree as ElementTree

import pytest
import yaml

from tendon_actuator_driver.lab import dashboards
from tendon_actuator_driver.lab.interfaces import message_definition

ROOT = Path(__file__).resolve().parents[1]
DASHBOARDS = ROOT / 'config' / 'dashboards'
CONFIG = ROOT / 'config' / 'two_actuators.yaml'
NUMERIC = {'float64', 'float32', 'int8', 'uint8', 'int16', 'uint16', 'int32', 'uint32',
           'int64', 'uint64', 'bool'}


def msg_fields(text: str) -> Dict[str, str]:
    """Field name -> type of a .msg text (constants and nested definitions left out)."""
    fields = {}
    for line in text.split('=' * 80)[0].splitlines():
        line = line.split('#', 1)[0].strip()
        match = re.fullmatch(r'([\w/\[\]<=]+)\s+(\w+)', line)
        if match:
            fields[match.group(2)] = match.group(1)
    return fields


@pytest.fixture(scope='module')
def topics() -> Dict[str, Dict[str, str]]:
    """Topic -> its message's fields, for every topic the node gives the configuration."""
    state = msg_fields((ROOT / 'tendon_actuator_msgs' / 'msg' / 'ActuatorState.msg')
                       .read_text(encoding='utf-8'))
    command = msg_fields(message_definition('std_msgs/msg/Float64'))
    assert state['tension'] == 'float64' and command == {'data': 'float64'}
    params = yaml.safe_load(CONFIG.read_text(encoding='utf-8'))['/**']['ros__parameters']
    known = {'/diagnostics': msg_fields(message_definition(
        'diagnostic_msgs/msg/DiagnosticArray'))}
    for name in params['actuators']:
        known[f'/{name}/state'] = state
        known[f'/{name}/tension_command'] = command
    return known


def foxglove_names(layout: dict) -> Tuple[List[Tuple[str, str]], Set[str]]:
    """(topic, field) of every Plot path, and every topic a diagnostics panel renders."""
    def panel_ids(node) -> List[str]:
        if isinstance(node, str):
            return [node]
        return panel_ids(node['first']) + panel_ids(node['second']) if node else []

    config = layout['configById']
    placed = panel_ids(layout['layout'])
    for panel in list(placed):
        if panel.startswith('Tab!'):
            for tab in config[panel]['tabs']:
                placed += panel_ids(tab['layout'])
    assert sorted(placed) == sorted(config), 'every panel placed once, every placed one set'
    plotted, rendered = [], set()
    for panel, settings in config.items():
        kind = panel.split('!', 1)[0]
        if kind == 'Plot':
            for path in settings['paths']:
                topic, _, field = path['value'].partition('.')
                plotted.append((topic, field))
        elif kind in ('DiagnosticSummary', 'DiagnosticStatusPanel'):
            rendered.add(settings['topicToRender'])
        else:
            assert kind == 'Tab', panel
    return plotted, rendered


def plotjuggler_names(text: str, known: Dict[str, Dict[str, str]]
                      ) -> Tuple[List[Tuple[str, str]], List[str]]:
    """(topic, field) of every curve (the longest known topic before it), subscribed topics."""
    root = ElementTree.fromstring(text.encode())
    assert root.tag == 'root' and root.find('tabbed_widget') is not None
    curves = []
    for curve in root.iter('curve'):
        name = curve.get('name')
        topic = max((t for t in known if name.startswith(t + '/')), key=len, default='')
        curves.append((topic or name, name[len(topic) + 1:] if topic else ''))
    [plugin] = [p for p in root.iter('plugin') if p.get('ID') == 'ROS2 Topic Subscriber']
    return curves, plugin.find('selected_topics').get('value').split(';')


def check(named: List[Tuple[str, str]], known: Dict[str, Dict[str, str]]) -> None:
    for topic, field in named:
        assert topic in known, f'{topic}: no such topic'
        assert known[topic].get(field) in NUMERIC, f'{topic}: no numeric field {field!r}'


def test_the_shipped_layouts_are_the_generators_output(tmp_path):
    written = dashboards.write_layouts(tmp_path, 'two_actuators',
                                       dashboards.actuators_of(CONFIG))
    for path in written:
        assert (DASHBOARDS / path.name).read_text(encoding='utf-8') == path.read_text(
            encoding='utf-8'), f'{path.name}: regenerate config/dashboards (README)'


def test_foxglove_layout_names_only_what_exists(topics):
    layout = json.loads((DASHBOARDS / 'foxglove_two_actuators.json').read_text())
    plotted, rendered = foxglove_names(layout)
    check(plotted, topics)
    assert rendered == {'/diagnostics'}
    for name in ('biceps', 'triceps'):  # tension vs setpoint, duty, length per actuator
        for field in ('tension', 'tension_setpoint', 'duty', 'tendon_length'):
            assert (f'/{name}/state', field) in plotted
    broken = json.loads(json.dumps(layout).replace('state.duty', 'state.dutty'))
    with pytest.raises(AssertionError, match='dutty'):
        check(foxglove_names(broken)[0], topics)


def test_plotjuggler_layout_names_only_what_exists(topics):
    text = (DASHBOARDS / 'plotjuggler_two_actuators.xml').read_text()
    curves, subscribed = plotjuggler_names(text, topics)
    check(curves, topics)
    assert sorted(subscribed) == sorted({topic for topic, _ in curves})
    assert ('/triceps/state', 'tendon_length') in curves
    with pytest.raises(AssertionError, match='no such topic'):
        check(plotjuggler_names(text.replace('/biceps/state/', '/bicep/state/'), topics)[0],
              topics)


def test_a_layout_for_another_configuration(tmp_path, capsys):
    assert dashboards.main(['--actuators', 'a', 'b', 'c', '--namespace', '/arm',
                            '--out', str(tmp_path), '--name', 'arm']) == 0
    layout = json.loads((tmp_path / 'foxglove_arm.json').read_text())
    plotted, _ = foxglove_names(layout)
    assert ('/arm/c/state', 'tendon_length') in plotted and len(plotted) == 3 * 5
    assert dashboards.main(['--config', str(tmp_path / 'foxglove_arm.json')]) == 2
    assert capsys.readouterr().err.startswith('dashboards: ')
