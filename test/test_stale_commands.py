"""Issue 21 item 2, issue 23 bug 5: nothing computed before a host stall reaches the bus.

The real control loop drives the real CanBackend over a virtual bus (`link_rig.Rig`, whose
clock the backend follows), and a stall is injected at every point of a cycle: after the
read, after the computation (before the write), and inside the write, between building
the frames and sending them (the age is judged just before each ``bus.send``). In host
and board mode, no frame computed before the stall may reach a board enabled after it
(`Rig.violations`, from the frames the boards saw).
"""

from dataclasses import replace

import pytest

from link_rig import Rig
from tendon_actuator_driver.runtime.control_loop import ControlLoop
from tendon_actuator_driver.runtime.params import default_settings

STALL = 2.0  # s: SIGSTOP/SIGCONT, longer than the boards' watchdog


@pytest.mark.parametrize("location", ["host", "board"])
@pytest.mark.parametrize("where", ["after read", "before write", "before send"])
def test_a_stall_anywhere_in_a_cycle_sends_nothing_computed_before_it(location, where):
    r = Rig(locations=[location])
    be = r.backend
    try:
        loop = ControlLoop(be, [replace(default_settings(), control_location=location)])
        read, write, send = be.read, be.write_commands, be._send_commands
        stall = {"armed": False, "in send": False}

        def reading():
            s = read()
            r.read_at = r.t
            if stall["armed"] and where == "after read":
                stall["armed"] = False
                r.t += STALL
            return s

        def writing(*args, **kw):
            if stall["armed"] and where == "before write":
                stall["armed"] = False
                r.t += STALL
            elif stall["armed"]:
                stall["armed"], stall["in send"] = False, True
            return write(*args, **kw)

        def sending(frames, computed_at):
            # The frames are built; the stall falls before they go to bus.send.
            if stall["in send"] and frames:
                stall["in send"] = False
                r.t += STALL
            return send(frames, computed_at)

        be.read, be.write_commands, be._send_commands = reading, writing, sending
        loop.activate()
        for k in range(300):
            r.step(heartbeat=k % 100 == 0)
            loop.step()
            r.take()
            if k == 100:
                assert loop.enable(0, True) is None and loop.command(0, 30.0) is None
        assert r.enabled(1, since=r.t - 0.01), "driving before the stall"
        stall["armed"] = True
        for _ in range(50):  # a board-mode frame is due at most every 20 ms
            r.step()
            loop.step()
            r.take()
            if not stall["armed"] and not stall["in send"]:
                break
        assert not stall["armed"] and not stall["in send"], "the stall was injected"
        assert r.violations == []
        assert not r.sent[-1].enable and be.bus_stats().stale_commands >= 1
    finally:
        r.close()
