"""The Fast DDS discovery settings of the node's own process (README: Start-up).

Fast DDS 2.14 (Jazzy's default middleware) sends a new participant's first announcement
before it listens: a participant already running answers at once, and when the answer
arrives within that fraction of a millisecond it is dropped; the new participant then
learns of the old one only at the old one's next periodic announcement, up to 3 s later.
The node cannot change the other processes, but two settings of its own participant,
both in a Fast DDS XML profile its process loads, make this rarer and shorter:

* with `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, where announcements go to the 32
  well-known ports of the domain on 127.0.0.1, the node lists those ports itself, highest
  participant id first: the participants already running hold the low ids, so they hear
  the first announcement last, and their answers more often arrive after the node
  listens (a narrower window, not a closed one);
* the node announces itself every second instead of every 3 s, so that a subscriber
  started after it, whose own first answer was dropped, sees it within a second.

`FASTRTPS_DEFAULT_PROFILES_FILE` names the profile, and only when the user has none of
their own (that variable, `FASTDDS_DEFAULT_PROFILES_FILE`, or a
`DEFAULT_FASTRTPS_PROFILES.xml` in the working directory) and the middleware is Fast DDS.
"""

from __future__ import annotations

import hashlib
import os
import stat
import tempfile
from typing import Mapping, MutableMapping, Optional

#: How often the node's participant announces itself (Fast DDS' default: 3 s).
ANNOUNCEMENT_PERIOD = 1.0
#: How many participant ids of the domain get the announcement on localhost: as many as
#: Jazzy's Fast DDS probes there itself under LOCALHOST (32, seen in packet captures); its
#: own list, expanded after ours, adds only the ports ours lacks.
LOCALHOST_PARTICIPANTS = 32
#: The environment variables by which a user gives Fast DDS their own profile file.
USER_PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
#: The file Fast DDS loads from the working directory when no variable names one.
USER_PROFILE_FILE = 'DEFAULT_FASTRTPS_PROFILES.xml'
_FASTDDS_RMWS = ('', 'rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp')


def metatraffic_port(domain_id: int, participant_id: int) -> int:
    """The well-known unicast discovery port of a participant (RTPS 2.2, 9.6.1.1)."""
    return 7400 + 250 * domain_id + 10 + 2 * participant_id


def localhost_only(environ: Mapping[str, str]) -> bool:
    """True when ROS keeps discovery on this machine (the range LOCALHOST).

    As Jazzy's rcl reads it: the deprecated ROS_LOCALHOST_ONLY=1 wins ("'localhost_only'
    is enabled, 'automatic_discovery_range' and 'static_peers' will be ignored"), else
    ROS_AUTOMATIC_DISCOVERY_RANGE.
    """
    if environ.get('ROS_LOCALHOST_ONLY', '').strip() == '1':
        return True
    return environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip().upper() == 'LOCALHOST'


def profile_xml(domain_id: int, localhost: bool) -> str:
    """The Fast DDS profile of the node's participant."""
    seconds = int(ANNOUNCEMENT_PERIOD)
    nanoseconds = int(round((ANNOUNCEMENT_PERIOD - seconds) * 1e9))
    peers = ''
    if localhost:
        locators = ''.join(
            '            <locator><udpv4><address>127.0.0.1</address>'
            f'<port>{metatraffic_port(domain_id, i)}</port></udpv4></locator>\n'
            for i in reversed(range(LOCALHOST_PARTICIPANTS)))
        peers = f'          <initialPeersList>\n{locators}          </initialPeersList>\n'
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- Written by tendon_actuator for its node's process: README, Start-up. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="tendon_actuator" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement><sec>{seconds}</sec><nanosec>{nanoseconds}</nanosec></leaseAnnouncement>
          </discovery_config>
{peers}        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def wanted_profile(environ: Mapping[str, str], cwd: str = '.') -> Optional[str]:
    """The profile text this process should load, or None (the user's own, or not Fast DDS)."""
    if environ.get('RMW_IMPLEMENTATION', '').strip() not in _FASTDDS_RMWS:
        return None
    if any(environ.get(name) for name in USER_PROFILE_VARIABLES):
        return None
    if os.path.exists(os.path.join(cwd, USER_PROFILE_FILE)):
        return None
    text = environ.get('ROS_DOMAIN_ID', '').strip() or '0'
    try:
        domain_id = int(text)
    except ValueError:
        return None  # rcl refuses it with its own message
    if not 0 <= domain_id <= 232:
        return None
    return profile_xml(domain_id, localhost_only(environ))


def use_discovery_profile(environ: Optional[MutableMapping[str, str]] = None,
                          directory: Optional[str] = None) -> Optional[str]:
    """Write the profile and name it in `environ` (before rclpy.init); its path, or None.

    The file lives in a directory only this user can write (`<tmp>/tendon_actuator_<uid>`)
    and its name carries its content's hash, so that every start with the same settings
    reuses one file and nothing needs removing.
    """
    environ = os.environ if environ is None else environ
    text = wanted_profile(environ)
    if text is None:
        return None
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    uid = os.getuid()
    if directory is None:
        directory = os.path.join(tempfile.gettempdir(), f'tendon_actuator_{uid}')
    path = os.path.join(directory, f'fastdds_{digest}.xml')
    try:
        os.makedirs(directory, mode=0o700, exist_ok=True)
        status = os.lstat(directory)
        if not stat.S_ISDIR(status.st_mode) or status.st_uid != uid or \
                status.st_mode & 0o022:
            return None  # not ours alone: Fast DDS' defaults rather than someone's profile
        if not os.path.exists(path):
            partial = f'{path}.{os.getpid()}'
            with open(partial, 'w') as f:
                f.write(text)
            os.replace(partial, path)
    except OSError:
        return None  # Fast DDS' defaults: slower discovery, nothing else
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
    return path


__all__ = ['ANNOUNCEMENT_PERIOD', 'LOCALHOST_PARTICIPANTS', 'USER_PROFILE_FILE',
           'USER_PROFILE_VARIABLES', 'localhost_only', 'metatraffic_port', 'profile_xml',
           'use_discovery_profile', 'wanted_profile']
