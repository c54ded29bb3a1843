"""See the robot twin move: MuJoCo's passive viewer, or a video rendered offscreen.

`sim.viewer: true` opens MuJoCo's passive viewer (`mujoco.viewer.launch_passive`) on the
twin's own model and data, synced from the control loop at 60 Hz of simulated time; it
needs a display, and without one configure fails with one line that says so.

`sim.record_video: FILE` renders the robot offscreen (`mujoco.Renderer`, EGL where no
display is: `MUJOCO_GL=egl` is set for it unless given) at `sim.video_rate` frames per
simulated second, in a process of its own, so that rendering (in software here, about
0.1 s of CPU a frame) never takes the control loop's interpreter: the loop hands each
frame's joint positions to a thread that writes them to the renderer's pipe. What FILE
is decides the writer, none of them a new dependency: `*.gif`, an animated GIF (Pillow,
which matplotlib brings); `*.mp4`, `*.mkv`, `*.webm`, `*.avi`, through `ffmpeg` when one
is on PATH (refused at configure when none is); anything else, a directory of PNG frames
(`frame_00000.png`, ...). The renderer finishes what it was given when the node stops.

`python -m tendon_actuator_sim.video MODEL.mjb FILE FPS WIDTH HEIGHT` is the renderer:
it reads frames of `nq` float64 joint positions on stdin until EOF.
"""

from __future__ import annotations

import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
from typing import Optional

import numpy as np

from tendon_actuator_driver.core.errors import ConfigurationError

VIDEO_SUFFIXES = ('.mp4', '.mkv', '.webm', '.avi', '.mov')
WIDTH, HEIGHT = 480, 360


def writer_kind(path: str) -> str:
    """'gif', 'ffmpeg' or 'png' (a directory of frames), from what `path` names."""
    suffix = os.path.splitext(path)[1].lower()
    if suffix == '.gif':
        return 'gif'
    if suffix in VIDEO_SUFFIXES:
        if shutil.which('ffmpeg') is None:
            raise ConfigurationError(
                f'sim.record_video: {path} needs ffmpeg on PATH, and there is none; name a '
                '.gif file, or a directory for PNG frames')
        return 'ffmpeg'
    return 'png'


def has_display() -> bool:
    """True where a window can open (an X or Wayland display, or not Linux)."""
    if not sys.platform.startswith('linux'):
        return True
    return bool(os.environ.get('DISPLAY') or os.environ.get('WAYLAND_DISPLAY'))


def check_display() -> None:
    """Raise ConfigurationError, in one line, where no window can open."""
    if not has_display():
        raise ConfigurationError('sim.viewer: true needs a display (DISPLAY is not set); '
                                 'sim.record_video: FILE renders offscreen instead')


class Viewer:
    """MuJoCo's passive viewer on a model and its data, synced on `sync()`."""

    def __init__(self, model, data) -> None:
        check_display()
        import mujoco.viewer
        try:
            self._handle = mujoco.viewer.launch_passive(model, data)
        except Exception as e:  # noqa: B902 - GLFW, mjpython on macOS: whatever it says
            raise ConfigurationError(f'sim.viewer: cannot open the viewer ({e})') from None

    def sync(self) -> None:
        """Show the data as it is now (a no-op once the user has closed the window)."""
        if self._handle.is_running():
            self._handle.sync()

    def close(self) -> None:
        """Close the window (safe to call twice)."""
        self._handle.close()


class VideoRecorder:
    """Frames of the robot's joint positions, rendered to `path` by a process of its own."""

    def __init__(self, model, path: str, fps: float) -> None:
        import mujoco
        writer_kind(path)  # refuses a video file without ffmpeg, here at configure
        self.path = path
        self.frames = 0
        self._dir = tempfile.mkdtemp(prefix='tendon_actuator_video_')
        model_file = os.path.join(self._dir, 'model.mjb')
        mujoco.mj_saveModel(model, model_file, None)
        env = dict(os.environ)
        if not has_display():
            env.setdefault('MUJOCO_GL', 'egl')
        self._log = open(os.path.join(self._dir, 'renderer.log'), 'w+b')
        self._proc = subprocess.Popen(
            [sys.executable, '-m', 'tendon_actuator_sim.video', model_file, path,
             f'{fps:g}', str(WIDTH), str(HEIGHT)],
            stdin=subprocess.PIPE, stdout=self._log, stderr=self._log, env=env)
        self._queue: 'queue.SimpleQueue[Optional[bytes]]' = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._feed, name='video', daemon=True)
        self._thread.start()

    def add(self, qpos: np.ndarray) -> None:
        """One frame: the joint positions now (never blocks the caller)."""
        self._queue.put(np.asarray(qpos, dtype='<f8').tobytes())
        self.frames += 1

    def _feed(self) -> None:
        while True:
            frame = self._queue.get()
            if frame is None:
                break
            try:
                self._proc.stdin.write(frame)
            except (BrokenPipeError, OSError):
                break
        try:
            self._proc.stdin.close()
        except OSError:
            pass

    def close(self, timeout: float = 120.0) -> str:
        """Let the renderer finish; return one line saying what was written."""
        if self._proc is None:
            return ''
        self._queue.put(None)
        self._thread.join()
        try:
            self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        code, self._proc = self._proc.returncode, None
        self._log.seek(0)
        err = self._log.read()
        self._log.close()
        shutil.rmtree(self._dir, ignore_errors=True)
        if code != 0:
            lines = err.decode(errors='replace').strip().splitlines()
            return f'video: the renderer failed ({lines[-1] if lines else f"exit {code}"})'
        return f'video: {self.frames} frames to {self.path}'


def _render(model_file: str, path: str, fps: float, width: int, height: int) -> int:
    import signal
    import mujoco
    # Ctrl-C reaches the whole process group: the sim stops, and then closes our stdin,
    # which is when this ends, with every frame it was given.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    model = mujoco.MjModel.from_binary_path(model_file)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height, width)
    camera = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, camera)
    kind = writer_kind(path)
    gif, ffmpeg = [], None
    if kind == 'png':
        os.makedirs(path, exist_ok=True)
    elif kind == 'ffmpeg':
        ffmpeg = subprocess.Popen(
            ['ffmpeg', '-loglevel', 'error', '-y', '-f', 'rawvideo', '-pix_fmt', 'rgb24',
             '-s', f'{width}x{height}', '-r', f'{fps:g}', '-i', '-', '-pix_fmt', 'yuv420p',
             path], stdin=subprocess.PIPE)
    from PIL import Image
    size = model.nq * 8
    count = 0
    stdin = sys.stdin.buffer
    while True:
        frame = stdin.read(size)
        if len(frame) < size:
            break
        data.qpos[:] = np.frombuffer(frame, dtype='<f8')
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera=camera)
        pixels = renderer.render()
        if kind == 'png':
            Image.fromarray(pixels).save(os.path.join(path, f'frame_{count:05d}.png'))
        elif kind == 'gif':
            gif.append(Image.fromarray(pixels).quantize(64))
        else:
            ffmpeg.stdin.write(pixels.tobytes())
        count += 1
    if kind == 'gif' and gif:
        gif[0].save(path, save_all=True, append_images=gif[1:], loop=0,
                    duration=int(round(1000.0 / fps)))
    if ffmpeg is not None:
        ffmpeg.stdin.close()
        if ffmpeg.wait() != 0:
            print(f'ffmpeg failed writing {path}', file=sys.stderr)
            return 1
    renderer.close()
    return 0


if __name__ == '__main__':
    raise SystemExit(_render(sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4]),
                             int(sys.argv[5])))
