"""The tendon length across restarts: an atomic, checksummed store of each reference.

The Hall sensor is single-turn, so the cumulative spool angle, and with it the tendon
length, is lost when the node stops. The node saves, per referenced actuator, the
cumulative angle, the single-turn reading and the length at that instant; on the next
start it accepts an entry only if the new single-turn reading agrees with the saved one
(the spool has not moved while the node was down), and otherwise says the length is
unreferenced. A spool turned by whole turns while unpowered cannot be told apart from
one that did not move: that is the limit of a single-turn sensor, stated in the README.

Writes go to a temporary file in the same directory, are flushed to disk, then renamed
over the store, so a crash leaves either the old store or the new one, never half of
one. A SHA-256 of the content catches a damaged or hand-edited file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import stat
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Dict, Tuple

from ..core.errors import TendonActuatorError

FORMAT = 'tendon_actuator/length_store'
VERSION = 1
TWO_PI = 2.0 * math.pi
#: The largest store read (bytes): an entry takes about 150 bytes, so 1 MiB holds over
#: 6000 actuators, far beyond MAX_ACTUATORS; a bigger file is not a store of ours.
MAX_BYTES = 1 << 20


class StoreError(TendonActuatorError):
    """The store exists but cannot be trusted (unreadable, wrong format, bad checksum)."""


class StoreFormatError(StoreError):
    """The file is not a length store of this version: someone else's, never written over.

    Not a regular file, not UTF-8 JSON, or JSON of another shape.
    """


@dataclass(frozen=True)
class StoredLength:
    """One actuator's length reference at the moment it was saved."""

    cumulative_angle: float
    """Cumulative spool angle (rad)."""
    hall_angle: float
    """Single-turn Hall reading at that angle, in [0, 2*pi) (rad)."""
    length: float
    """Observed tendon length at that angle (m)."""


def _digest(payload: dict) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(',', ':'))
    return hashlib.sha256(text.encode()).hexdigest()


def save(path: Path, entries: Dict[str, StoredLength]) -> None:
    """Write `entries` to `path` atomically, with a checksum."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {'format': FORMAT, 'version': VERSION, 'saved_at': time.time(),
               'actuators': {name: asdict(e) for name, e in sorted(entries.items())}}
    document = dict(payload, sha256=_digest(payload))
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', dir=str(path.parent))
    try:
        with os.fdopen(fd, 'w') as f:
            json.dump(document, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    # The rename itself must reach the disk too.
    dir_fd = os.open(str(path.parent), os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def load(path: Path) -> Dict[str, StoredLength]:
    """Read the store; {} if there is none. Raises StoreError if it cannot be trusted.

    StoreFormatError (a StoreError) when the file is not a store of ours (`check_format`):
    the node then refuses to start rather than write over someone else's file.
    """
    path = Path(path)
    if not path.exists():
        return {}
    document = _read(path)
    entries = _structure(path, document)
    checksum = document.pop('sha256', None)
    if checksum != _digest(document):
        raise StoreError(f'{path}: checksum mismatch (damaged or edited)')
    for name, e in entries.items():
        if not all(math.isfinite(v) for v in asdict(e).values()) \
                or not 0.0 <= e.hall_angle < TWO_PI:
            raise StoreError(f'{path}: entry {name} holds impossible values')
    return entries


_FIELDS = tuple(StoredLength.__dataclass_fields__)


def _structure(path: Path, document) -> Dict[str, StoredLength]:
    """The entries of a parsed store; StoreFormatError if it is not shaped like one."""
    if not isinstance(document, dict) or document.get('format') != FORMAT:
        raise StoreFormatError(f'{path}: not a tendon_actuator length store (no "format": '
                               f'"{FORMAT}")')
    if document.get('version') != VERSION:
        raise StoreFormatError(f"{path}: length store version {document.get('version')!r}, "
                               f'this node reads version {VERSION}')
    actuators = document.get('actuators')
    if not isinstance(actuators, dict):
        raise StoreFormatError(f'{path}: "actuators" must map actuator names to entries')
    entries = {}
    for name, e in actuators.items():
        if not isinstance(e, dict) or sorted(e) != sorted(_FIELDS) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in e.values()):
            raise StoreFormatError(f'{path}: entry {name!r} must hold the numbers '
                                   f"{', '.join(_FIELDS)}")
        entries[name] = StoredLength(**{k: float(v) for k, v in e.items()})
    return entries


def check_format(path: Path) -> None:
    """Raise StoreFormatError if `path` exists and is not shaped like a store.

    Not a regular file, unreadable, not JSON, or JSON of another shape: someone else's
    file. A store that fails its checksum passes here: that is a damaged store, refused at
    configure with the lengths unreferenced (load).
    """
    path = Path(path)
    if os.path.lexists(path):
        _structure(path, _read(path))


def _read(path: Path):
    """The parsed JSON of an existing store file; StoreFormatError if it cannot be one.

    Only a regular file is read (never a device, a FIFO or a directory: `/dev/zero` would
    be read forever), at most MAX_BYTES of it, and it must be UTF-8 JSON: any other file
    (a copy of /etc/passwd, a YAML file, an empty file) is someone else's, never written
    over. A store of ours is always complete JSON, since it is written atomically.
    """
    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        raise StoreFormatError(f'{path}: cannot read it ({e.strerror or e})') from None
    if not stat.S_ISREG(mode):
        raise StoreFormatError(f'{path}: not a regular file')
    try:
        with open(path, 'rb') as f:
            data = f.read(MAX_BYTES + 1)
    except OSError as e:
        raise StoreFormatError(f'{path}: cannot read it ({e.strerror or e})') from None
    if len(data) > MAX_BYTES:
        raise StoreFormatError(f'{path}: larger than {MAX_BYTES} bytes, not a length store')
    try:
        return json.loads(data.decode('utf-8'))
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        what = 'empty' if not data.strip() else f'not JSON ({str(e).splitlines()[0][:80]})'
        raise StoreFormatError(f'{path}: {what}, not a length store') from None


def angle_offset(saved: float, reading: float) -> float:
    """Signed single-turn difference reading - saved, in [-pi, pi) (rad)."""
    return (reading - saved + math.pi) % TWO_PI - math.pi


def check(entry: StoredLength, reading: float, tolerance: float) -> Tuple[bool, float, str]:
    """Check a saved entry against today's single-turn `reading`.

    Returns (accepted, offset, reason): when accepted, the cumulative angle now is
    `entry.cumulative_angle + offset`.
    """
    offset = angle_offset(entry.hall_angle, reading)
    if abs(offset) > tolerance:
        return False, offset, (
            f'stored single-turn angle {entry.hall_angle:.4f} rad disagrees with the '
            f'reading {reading:.4f} rad by {offset:+.4f} rad (restore_tolerance '
            f'{tolerance:g} rad): either the spool moved while the node was down or the '
            'store was written by another bench; set the length again')
    return True, offset, 'restored from the length store'


#: Values of the `length_store` parameter that turn the store off.
OFF_WORDS = ('', 'off', 'none')


def is_off(value: str) -> bool:
    """True when a `length_store` value turns the store off ('', 'off' or 'none')."""
    return str(value).strip().lower() in OFF_WORDS


def default_path(node_name: str, backend: str = '') -> str:
    """Where a node keeps its store by default.

    `$ROS_HOME/tendon_actuator/<namespace>/<node>.<backend>.json`, from the fully
    qualified, resolved node name (`/arm/left`), so that two nodes renamed or put in
    namespaces apart, and a sim and a driver of the same name, never share a store: each
    store describes the spools of one backend. A bare name has no namespace.
    """
    home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    parts = [p for p in node_name.split('/') if p] or ['tendon_actuator']
    leaf = f'{parts[-1]}.{backend}.json' if backend else f'{parts[-1]}.json'
    return os.path.join(home, 'tendon_actuator', *parts[:-1], leaf)
