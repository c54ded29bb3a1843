"""Every value a parameter advertises reaches the board (issue 21.7), without rclpy.

A value inside a parameter's advertised range that the board's float32 encoding or its
CONFIG key's range refused ended the driver from the parameter callback (`kff` 0.1,
`spool_radius` 0.05: float32(0.1) is 0.10000000149 > 0.1). Here each end of every range
that reaches a CONFIG key, node-wide (control_rate), per actuator (`runtime.params`) and
the driver's own (`canbus.parameters`), in host and board mode, goes through what
configure does with it: `from_parameters`, then `configure_actuator` with the settings
the control loop sends, then the emulated board's own check of each wire value.
"""

from __future__ import annotations

import pytest

from tendon_actuator_driver.canbus import parameters as can_parameters
from tendon_actuator_driver.canbus import protocol as p
from tendon_actuator_driver.core.errors import ConfigurationError
from tendon_actuator_driver.runtime.loop_types import board_settings
from tendon_actuator_driver.runtime.params import ACTUATOR_PARAMS, settings_from

NAMES = ['a', 'b']


def values(names=NAMES, **changed):
    """The parameter values of a driver with actuators `names`: defaults, then `changed`."""
    v = {s.name: s.default for s in can_parameters.BUS_PARAMETERS}
    v['control_rate'] = 1000.0
    for a in names:
        v.update({f'{a}.{s.name}': s.default for s in ACTUATOR_PARAMS})
        v.update({f'{a}.{s.name}': s.default for s in can_parameters.ACTUATOR_PARAMETERS})
    v.update(changed)
    return v


def ends(specs, prefix=''):
    """(name, value) of each end of every numeric range in `specs`."""
    for s in specs:
        if s.low is not None and not isinstance(s.default, bool):
            for x in (s.low, s.high):
                yield f'{prefix}{s.name}', type(s.default)(x)


CONTROL_RATE = [('control_rate', 10.0), ('control_rate', 5000.0)]
CASES = [(loc, name, x) for loc in ('board', 'host')
         for name, x in (CONTROL_RATE + list(ends(ACTUATOR_PARAMS, 'a.'))
                         + list(ends(can_parameters.ACTUATOR_PARAMETERS, 'a.')))]


def board_accepts(wire):
    """The CONFIG keys a board refuses of `wire` (key -> float32 value)."""
    return {p.ConfigKey(k).name: v for k, v in wire.items()
            if p.check_config_value(k, p.to_float32(v)) != p.ConfigResult.OK}


@pytest.mark.parametrize('location, name, value', CASES,
                         ids=[f'{c[0]}: {c[1]}={c[2]:g}' for c in CASES])
def test_every_advertised_value_reaches_the_board(location, name, value):
    # One actuator for the loop rate: two host-mode ones at 5 kHz are over the bus budget,
    # a refusal of its own (test_board_mode).
    names = NAMES[:1] if name == 'control_rate' else NAMES
    v = values(names, **{f'{a}.control_location': location for a in names}, **{name: value})
    if (location, name, value) == ('host', 'control_rate', 5000.0):
        # No classic bus carries a 5 kHz host loop: refused with the bus load, at start-up.
        with pytest.raises(ConfigurationError, match='worst-case CAN bus load'):
            can_parameters.from_parameters(names, v.__getitem__)
        return
    be = can_parameters.from_parameters(names, v.__getitem__)
    settings = settings_from({s.name: v[f'a.{s.name}'] for s in ACTUATOR_PARAMS})
    be.configure_actuator(0, board_settings(settings))  # as the loop does in board mode
    for link in be._acts:
        assert board_accepts(link.settings) == {}, (name, value)


def test_the_top_of_kff_and_spool_radius_is_what_the_board_holds():
    """The two of the report: in range on the wire, as the board's float32 compares."""
    for name, top in (('kff', 0.1), ('spool_radius', 0.05)):
        key, wire = p.setting_to_wire(name, top)
        assert p.check_config_value(key, wire) == p.ConfigResult.OK
        with pytest.raises(ConfigurationError, match='out of range'):
            p.setting_to_wire(name, top * 1.001)


def test_a_board_watchdog_shorter_than_the_board_takes_is_refused_by_name():
    v = values(**{'a.board_watchdog_timeout': 0.001})
    with pytest.raises(ConfigurationError, match=r"'a\.board_watchdog_timeout' = 0\.001"):
        can_parameters.check_parameters(NAMES, v.__getitem__)


@pytest.mark.parametrize('ids', [(3, 3), (2, 0)], ids=['both 3', '2 and 0 (position 2)'])
def test_two_boards_with_one_node_id_are_refused_naming_both(ids):
    v = values(**{'a.node_id': ids[0], 'b.node_id': ids[1]})
    with pytest.raises(ConfigurationError) as caught:
        can_parameters.check_parameters(NAMES, v.__getitem__)
    assert "'a.node_id' and 'b.node_id'" in str(caught.value), caught.value
