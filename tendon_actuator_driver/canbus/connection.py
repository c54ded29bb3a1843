"""The connection check of one board: identity, sign conventions, configuration read-back.

At every connection the driver asks a board who it is (CONFIG IDENTIFY); a board speaking
another protocol version, or with other sign conventions, is refused. A matching one is
sent every setting, then a COMMIT counting them; once the COMMIT is acknowledged every
setting is read back, and a board holding anything but what was sent is refused too.
Until all is answered, the missing part is sent again every ``config_retry`` seconds.

Pure bookkeeping on a :class:`~.link.BoardLink`, no I/O: each function returns the frames
to send, and the backend (which holds the lock) sends them and wakes its waiters.
"""

from __future__ import annotations

import logging
import math
from typing import Iterable, List, Optional, Sequence

from . import protocol as p
from .link import BoardLink, LINK_UP

_LOG = logging.getLogger(__name__)


def identify(a: BoardLink, now: float) -> List[p.CanFrame]:
    """Ask board `a` who it is; its configuration follows a matching identity."""
    a.identity = None
    a.refused = ""
    a.identity_sent_at = now
    return [p.make_config(a.node_id, p.ConfigKey.IDENTIFY, 0.0)]


def refuse(a: BoardLink, why: str) -> None:
    """Refuse board `a` for `why` (logged once): it reports CONFIG_REFUSED."""
    if not a.refused:
        _LOG.error("node %d refused: %s", a.node_id, why)
    a.refused = why
    a.config_error = why


def on_identity(a: BoardLink, ident: p.Identity, now: float) -> List[p.CanFrame]:
    """Check the identity a board sent; a matching one gets its configuration."""
    if a.identity is not None and a.identity == ident:
        return []  # a repeat (it also sends one at boot)
    if ident.protocol != p.PROTOCOL_VERSION:
        refuse(a, f"identity: board speaks protocol {ident.protocol}, the driver "
                  f"{p.PROTOCOL_VERSION}; update its firmware or the driver")
        return []
    if ident.conventions != p.REQUIRED_CONVENTIONS:
        missing = p.Convention(p.REQUIRED_CONVENTIONS & ~ident.conventions)
        refuse(a, f"sign conventions 0x{ident.conventions:02X} differ from the "
                  f"protocol's 0x{p.REQUIRED_CONVENTIONS:02X} (not: {missing!r}); "
                  "fix the board's wiring or firmware signs")
        return []
    a.identity = ident
    return push_config(a, now)


def push_config(a: BoardLink, now: float,
                keys: Optional[Iterable[int]] = None) -> List[p.CanFrame]:
    """Settings `keys` (default: all) of board `a`, then a COMMIT counting them.

    Nothing is sent to a board whose identity is not known yet (it follows) or that
    the driver refuses.
    """
    if a.identity is None or a.refused:
        return []
    full = keys is None
    keys = sorted(set(a.settings if keys is None else keys))
    frames = [p.make_config(a.node_id, k, a.settings[k]) for k in keys]
    frames.append(p.make_config(a.node_id, p.ConfigKey.COMMIT, float(len(keys))))
    a.awaiting |= set(keys) | {int(p.ConfigKey.COMMIT)}
    a.batch_full = a.batch_full or full
    a.config_sent_at = now
    a.stats.config_pushes += 1
    return frames


def retry(acts: Sequence[BoardLink], now: float, config_retry: float) -> List[p.CanFrame]:
    """Whatever of the check is unanswered after `config_retry` (s), sent again."""
    frames: List[p.CanFrame] = []
    for a in acts:
        if a.link != LINK_UP or a.refused:
            continue
        if a.identity is None:
            if now - a.identity_sent_at > config_retry:
                frames += identify(a, now)
        elif (a.awaiting or a.reading) and now - a.config_sent_at > config_retry:
            a.reading = set()
            frames += push_config(a, now)
    return frames


def on_config_ack(a: BoardLink, ack: p.ConfigAck, now: float) -> List[p.CanFrame]:
    """Take a board's answer to a CONFIG write or read; return the frames it calls for."""
    frames: List[p.CanFrame] = []
    key = ack.key
    if key == p.ConfigKey.CLEAR_FAULTS:
        a.clear_acked = True
        a.clear_left = int(ack.value) if math.isfinite(ack.value) else -1
    elif key == p.ConfigKey.IDENTIFY:  # a v1 board: it does not know the key
        refuse(a, "identity: the board does not answer IDENTIFY "
                  f"({ack.result.name}); it does not speak protocol 2")
    elif key & p.READ_FLAG:
        k = key & ~p.READ_FLAG
        want = a.settings.get(k)
        if want is not None and not (ack.result == p.ConfigResult.OK
                                     and p.to_float32(want) == ack.value):
            refuse(a, f"read-back of {key_name(k)}: the board holds {ack.value:g}, "
                      f"the driver sent {want:g}")
        a.reading.discard(k)
    elif key == p.ConfigKey.COMMIT:
        if ack.result == p.ConfigResult.OK:
            a.awaiting.discard(key)
            if a.batch_full and not a.awaiting:
                # Read every setting back: what is in effect is what was sent.
                a.batch_full = False
                a.reading = set(a.settings)
                frames += [p.make_config(a.node_id, k | p.READ_FLAG, 0.0) for k in a.reading]
        else:  # a write of the batch was lost: the board changed nothing; send again
            a.stats.commits_refused += 1
            a.config_sent_at = -math.inf
    else:
        if ack.result != p.ConfigResult.OK:
            a.stats.config_rejected += 1
            refuse(a, f"the board refused {key_name(key)} = "
                      f"{a.settings.get(key, math.nan):g}: {ack.result.name}")
        a.awaiting.discard(key)
    if (not a.awaiting and not a.reading and a.status is not None and a.link == LINK_UP
            and not a.refused and a.status.flags & p.StatusFlag.CONFIGURED):
        a.configured = True
    return frames


def key_name(key: int) -> str:
    """The ConfigKey name of `key`, or its number."""
    try:
        return p.ConfigKey(key).name
    except ValueError:
        return f"key 0x{key:02X}"
