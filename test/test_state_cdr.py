"""The hand-packed ActuatorState bytes are what rclpy itself reads back, field by field."""

import math

import numpy as np
import pytest

pytest.importorskip('rclpy')
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from tendon_actuator_msgs.msg import ActuatorState  # noqa: E402

from tendon_actuator_driver.runtime.state_cdr import (  # noqa: E402
    ADAPTATION_FIELDS, MIDDLE_FIELDS, TERM_FIELDS, ActuatorStateEncoder)

FIELDS = [f for f in ActuatorState.get_fields_and_field_types() if f != 'header']


def test_encoder_knows_every_field():
    assert FIELDS == ['name', 'measured', 'mode', 'faults', 'watchdog_tripped',
                      *MIDDLE_FIELDS, 'length_referenced', *TERM_FIELDS, *ADAPTATION_FIELDS,
                      'adaptation']


@pytest.mark.parametrize('name', ['a', 'ab', 'abc', 'abcd', 'biceps', 'elbow_flexor_2', ''])
@pytest.mark.parametrize('seed', [0, 1])
def test_round_trip_through_rclpy(name, seed):
    rng = np.random.default_rng(seed)
    middle = rng.normal(size=len(MIDDLE_FIELDS)).tolist()
    middle[2] = math.nan  # NaN for 'not measured' must survive
    terms = rng.normal(size=len(TERM_FIELDS) + len(ADAPTATION_FIELDS)).tolist()
    terms[-1] = math.nan  # a confidence the device does not report
    adaptation = [ActuatorState.ADAPTATION_FROZEN, ActuatorState.ADAPTATION_UNKNOWN][seed]
    enc = ActuatorStateEncoder(name, name + '_frame')
    data = enc.encode(1797000000, 123456789, True, 3, 0x1F, bool(seed), middle, True, terms,
                      adaptation)
    msg = deserialize_message(data, ActuatorState)
    assert msg.header.stamp.sec == 1797000000 and msg.header.stamp.nanosec == 123456789
    assert msg.header.frame_id == name + '_frame' and msg.name == name
    assert (msg.measured, msg.mode, msg.faults, msg.watchdog_tripped,
            msg.length_referenced) == (True, 3, 0x1F, bool(seed), True)
    got = [getattr(msg, f) for f in MIDDLE_FIELDS]
    np.testing.assert_array_equal(got, middle)
    np.testing.assert_array_equal(
        [getattr(msg, f) for f in (*TERM_FIELDS, *ADAPTATION_FIELDS)], terms)
    assert msg.adaptation == adaptation
    assert len(data) == len(serialize_message(msg))
