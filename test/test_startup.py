"""The node process's Fast DDS discovery profile (README: Start-up); nothing here is timed.

What the profile must say, when the package must leave the middleware alone (the user's
own profile, another middleware), that Fast DDS reads it without complaint, and that the
installed `sim` really announces itself with it: highest participant id first.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from tendon_actuator_driver.runtime import discovery

NS = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
SO_TIMESTAMPNS = getattr(socket, 'SO_TIMESTAMPNS', 35)  # Linux


def spec_port(domain, participant):
    """RTPS 2.2, 9.6.1.1: PB + DG * domain + d1 + PG * participant (7400, 250, 10, 2)."""
    return 7400 + 250 * domain + 10 + 2 * participant


def peer_ports(text):
    root = ET.fromstring(text)
    return [int(p.text) for p in root.iterfind('.//f:initialPeersList/f:locator/f:udpv4/f:port',
                                               NS)]


def announcement_period(text):
    lease = ET.fromstring(text).find('.//f:discovery_config/f:leaseAnnouncement', NS)
    return int(lease.find('f:sec', NS).text) + int(lease.find('f:nanosec', NS).text) * 1e-9


def test_on_localhost_the_profile_lists_the_domain_ports_highest_id_first():
    text = discovery.wanted_profile({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                                     'ROS_DOMAIN_ID': '7'})
    assert peer_ports(text) == [spec_port(7, i) for i in range(31, -1, -1)]
    assert peer_ports(text)[-1] == 9160
    assert announcement_period(text) == pytest.approx(1.0)
    root = ET.fromstring(text)
    assert root.find('.//f:participant', NS).get('is_default_profile') == 'true'
    addresses = {a.text for a in root.iterfind('.//f:udpv4/f:address', NS)}
    assert addresses == {'127.0.0.1'}
    # No domain set: ROS' default, 0.
    text = discovery.wanted_profile({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'localhost'})
    assert peer_ports(text)[-1] == 7410


@pytest.mark.parametrize('environ', [
    {},
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'},
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'},
])
def test_beyond_localhost_the_initial_peers_are_left_to_multicast(environ):
    # A list of initial peers would replace Fast DDS' multicast announcements: other
    # machines would no longer hear the node.
    text = discovery.wanted_profile(environ)
    assert peer_ports(text) == []
    assert ET.fromstring(text).find('.//f:initialPeersList', NS) is None
    assert announcement_period(text) == pytest.approx(1.0)


def test_the_deprecated_localhost_only_still_means_localhost():
    text = discovery.wanted_profile({'ROS_LOCALHOST_ONLY': '1', 'ROS_DOMAIN_ID': '3'})
    assert peer_ports(text)[0] == spec_port(3, 31)
    # It wins over the range, as in Jazzy's rcl (librcl: "'localhost_only' is enabled,
    # 'automatic_discovery_range' and 'static_peers' will be ignored.").
    assert discovery.localhost_only({'ROS_LOCALHOST_ONLY': '1',
                                     'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
    assert not discovery.localhost_only({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})


@pytest.mark.parametrize('environ', [
    {'FASTRTPS_DEFAULT_PROFILES_FILE': '/somewhere/mine.xml'},
    {'FASTDDS_DEFAULT_PROFILES_FILE': '/somewhere/mine.xml'},
    {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
    {'ROS_DOMAIN_ID': 'seven'},
    {'ROS_DOMAIN_ID': '233'},
])
def test_the_users_own_profile_or_another_middleware_is_left_alone(tmp_path, environ):
    environ = dict(environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    before = dict(environ)
    assert discovery.wanted_profile(environ) is None
    assert discovery.use_discovery_profile(environ, directory=str(tmp_path)) is None
    assert environ == before
    assert list(tmp_path.iterdir()) == []


def test_a_profile_file_in_the_working_directory_wins(tmp_path):
    (tmp_path / 'DEFAULT_FASTRTPS_PROFILES.xml').write_text('<dds/>')
    assert discovery.wanted_profile({}, cwd=str(tmp_path)) is None
    assert discovery.wanted_profile({}, cwd=str(tmp_path / 'elsewhere')) is not None


def test_the_profile_file_is_private_and_reused(tmp_path):
    directory = tmp_path / 'private'
    environ = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': '12'}
    path = discovery.use_discovery_profile(environ, directory=str(directory))
    assert environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == path
    assert open(path).read() == discovery.wanted_profile(environ | {
        'FASTRTPS_DEFAULT_PROFILES_FILE': ''})
    assert directory.stat().st_mode & 0o777 == 0o700
    again = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': '12'}
    assert discovery.use_discovery_profile(again, directory=str(directory)) == path
    other = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': '13'}
    assert discovery.use_discovery_profile(other, directory=str(directory)) != path
    assert sorted(p.name for p in directory.iterdir()) == sorted(
        os.path.basename(p) for p in (path, other['FASTRTPS_DEFAULT_PROFILES_FILE']))


def test_a_directory_others_may_write_is_not_used(tmp_path):
    shared = tmp_path / 'shared'
    shared.mkdir()
    shared.chmod(0o777)
    environ = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    assert discovery.use_discovery_profile(environ, directory=str(shared)) is None
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in environ
    assert list(shared.iterdir()) == []


PARTICIPANT = """
import sys
from tendon_actuator_driver.runtime.discovery import use_discovery_profile
print(use_discovery_profile(), flush=True)
import rclpy
rclpy.init()
node = rclpy.create_node('profile_check')
node.destroy_node()
rclpy.shutdown()
"""


def participant(env):
    return subprocess.run([sys.executable, '-c', PARTICIPANT], env=env, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=60)


def test_fast_dds_reads_the_profile_without_complaint(tmp_path):
    env = dict(os.environ, TMPDIR=str(tmp_path))
    for name in discovery.USER_PROFILE_VARIABLES:
        env.pop(name, None)
    ours = participant(env)
    assert ours.returncode == 0, ours.stderr
    path = ours.stdout.splitlines()[0]
    assert path.startswith(str(tmp_path))
    said = ours.stdout + ours.stderr  # Fast DDS logs to stdout
    assert 'XMLPARSER' not in said and 'Error' not in said, said
    # The control: a broken profile of the user's is the one read (and complained about),
    # so the variable is what this Fast DDS reads, and ours was read without an error.
    broken = tmp_path / 'mine.xml'
    broken.write_text(open(path).read().replace('<sec>1</sec>', '<sec>x</sec>'))
    theirs = participant(dict(env, FASTRTPS_DEFAULT_PROFILES_FILE=str(broken)))
    assert theirs.stdout.splitlines()[0] == 'None'
    assert 'XMLPARSER' in theirs.stdout + theirs.stderr


class Ports:
    """UDP sockets on the discovery ports of some participant ids of a domain."""

    def __init__(self, domain, participants):
        self.ids = {}
        for i in participants:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            s.bind(('127.0.0.1', spec_port(domain, i)))
            self.ids[s] = i

    def first_rtps(self, timeout=30.0):
        """Kernel receive time (ns) of the first RTPS datagram on each port, by id."""
        times = {}
        while len(times) < len(self.ids):
            ready, _, _ = select.select(list(self.ids), [], [], timeout)
            assert ready, f'no announcement on the ports of participants {list(self.ids.values())}'
            for s in ready:
                data, ancillary, _, _ = s.recvmsg(65536, socket.CMSG_SPACE(16))
                if data[:4] != b'RTPS' or self.ids[s] in times:
                    continue
                for level, kind, payload in ancillary:
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                        seconds, nanoseconds = struct.unpack('qq', payload[:16])
                        times[self.ids[s]] = seconds * 10**9 + nanoseconds
        return times

    def close(self):
        for s in self.ids:
            s.close()


def announcement_order(node_process, ros_domain, tmp_path):
    """Participant ids 31 and 30 in the order the sim's first announcement reached them."""
    ports = Ports(ros_domain, (30, 31))
    try:
        proc = node_process('sim', {'actuators': ['biceps'],
                                    'length_store': str(tmp_path / 'store.json')})
        times = ports.first_rtps()
        proc.stop()
    finally:
        ports.close()
    return sorted(times, key=times.get)


def test_the_sim_announces_itself_to_the_highest_participant_ids_first(
        node_process, ros_domain, tmp_path, monkeypatch):
    for name in discovery.USER_PROFILE_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    assert announcement_order(node_process, ros_domain, tmp_path) == [31, 30]


def test_the_users_own_profile_wins_in_the_sim(node_process, ros_domain, tmp_path,
                                               monkeypatch):
    mine = tmp_path / 'mine.xml'
    mine.write_text('<?xml version="1.0" encoding="UTF-8"?>\n'
                    f'<dds xmlns="{NS["f"]}"><profiles><participant profile_name="mine" '
                    'is_default_profile="true"><rtps/></participant></profiles></dds>\n')
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', str(mine))
    order = announcement_order(node_process, ros_domain, tmp_path)
    assert order == [30, 31]  # Fast DDS' own order: lowest id first
