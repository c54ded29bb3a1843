"""Seeing the robot twin move, and the joints' effort (issue 25, item 7).

A viewer where a display is, a video where none is, and effort on joint_states.
"""

import shutil

import numpy as np
import pytest

mujoco = pytest.importorskip('mujoco')

from tendon_actuator_driver.core.errors import ConfigurationError  # noqa: E402
from tendon_actuator_sim.robot import RobotTwin  # noqa: E402
from tendon_actuator_sim.robot_backend import RobotSimBackend  # noqa: E402

ELBOW = ['biceps', 'triceps']


def elbow_backend(**kwargs):
    return RobotSimBackend(ELBOW, dt=1e-3, model='elbow', tendons=ELBOW, seed=0,
                           slack=[0.05, 0.05], **kwargs)


def test_record_video_renders_the_robot_offscreen_to_a_gif(tmp_path):
    from PIL import Image
    path = tmp_path / 'elbow.gif'
    sim = elbow_backend(record_video=str(path), video_rate=10.0)
    sim.open()
    for _ in range(600):                      # 0.6 s, slack tendons: the forearm falls
        sim.write(np.zeros(2), np.zeros(2, dtype=bool))
    sim.close()
    with Image.open(path) as gif:
        # 6 rendered; Pillow merges identical neighbours (the first, at rest) into one.
        assert 4 <= gif.n_frames <= 6 and gif.size == (480, 360)
        first = np.asarray(gif.convert('RGB'))
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert('RGB'))
    assert first.std() > 5.0                  # something is drawn
    assert np.abs(first.astype(int) - last).mean() > 0.5   # and it moved


def test_without_a_display_or_a_writer_the_refusal_is_one_line(monkeypatch):
    monkeypatch.delenv('DISPLAY', raising=False)
    monkeypatch.delenv('WAYLAND_DISPLAY', raising=False)
    with pytest.raises(ConfigurationError, match=r'^sim.viewer: true needs a display'):
        elbow_backend(viewer=True)
    if shutil.which('ffmpeg') is None:
        with pytest.raises(ConfigurationError, match='needs ffmpeg on PATH.*\\.gif'):
            elbow_backend(record_video='out/elbow.mp4')


def test_joint_effort_is_the_tendons_tension_through_their_moment_arms():
    twin = RobotTwin('wrist', ['fcr', 'fcu', 'ecr', 'ecu'], seed=0, slack=0.0)
    duty = np.array([0.2, 0.1, 0.15, 0.05])
    for _ in range(300):
        twin.step(duty)
    arms = twin.moment_arms()          # where the next step applies the tensions
    twin.step(duty)
    tension = twin.plant.tension
    assert (tension > 5.0).all()
    np.testing.assert_allclose(twin.joint_efforts, arms.T @ tension, rtol=1e-9, atol=1e-12)
