"""The plant's far-end option: the spring's end moved by the robot, not fixed (issue 13)."""

import dataclasses

import numpy as np
import pytest

from tendon_actuator_driver.core.plant import Plant, PlantParams

QUIET = dataclasses.replace(PlantParams(), load_cell_noise=0.0, load_cell_offset_sigma=0.0,
                            hall_noise=0.0, current_noise=0.0)
K = 1.0 / (1.0 / QUIET.spring_stiffness + 1.0 / QUIET.tendon_stiffness)


def test_a_far_end_that_never_moves_is_the_bench():
    bench = Plant(3, QUIET, seed=4, slack=0.002)
    robot = Plant(3, QUIET, seed=4, slack=0.002, far_end=True)
    duty = np.array([0.1, 0.3, -0.05])
    zero = np.zeros(3)
    for _ in range(2000):
        bench.step(duty)
        robot.step(duty, zero, zero)
    np.testing.assert_array_equal(robot.tension, bench.tension)
    np.testing.assert_array_equal(robot.tendon_length, bench.tendon_length)
    assert bench.tension.max() > 50.0


def test_pulling_the_far_end_out_stretches_the_tendon_by_as_much():
    """Spool unpowered and stuck by friction: tension = K * (pull - slack)."""
    p = Plant(2, QUIET, slack=np.array([0.0, 0.001]), far_end=True)
    pull = np.array([0.0002, 0.0012])      # m, below the friction's dead band at the spool
    for _ in range(50):
        p.step(np.zeros(2), pull, np.zeros(2))
    np.testing.assert_allclose(p.tension, K * np.array([0.0002, 0.0002]), rtol=1e-9)
    np.testing.assert_allclose(p.load_displacement, -pull)
    # Pushed in instead: the tendon is slack, tension exactly zero.
    p.step(np.zeros(2), -pull, np.zeros(2))
    np.testing.assert_array_equal(p.tension, [0.0, 0.0])


def test_the_far_end_is_given_to_a_far_end_plant_and_only_to_one():
    with pytest.raises(ValueError, match='far_end_length and far_end_velocity'):
        Plant(1, QUIET, far_end=True).step(np.zeros(1))
    with pytest.raises(ValueError, match='far_end=True'):
        Plant(1, QUIET).step(np.zeros(1), np.zeros(1), np.zeros(1))
