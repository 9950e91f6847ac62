"""The graph split over two hosts, as a vehicle computer and a ground station would run it.

Two network namespaces joined by a veth pair stand for the two machines: each has only its
loopback and its end of the link, so whatever reaches the other side crossed the link. The
simulator runs in the vehicle namespace, the learning nodes (histogram, proximity, learner,
avoidance) in the ground-station one, found by ordinary DDS discovery (multicast on the
subnet). A probe in each namespace checks what a user would: the ground station estimates
distances from the vehicle's frames, and the vehicle flies by the ground station's cmd_vel.
It needs root (CI has it) and skips with the reason elsewhere; DELFLY_REQUIRE_NETNS=1 makes
that a failure instead.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from graph_helpers import RunningGraph, learning_processes

pytestmark = pytest.mark.integration

PEER = Path(__file__).with_name('ros_peer.py')
FRAME_BYTES = 128 * 96 * 3  # one simulated rgb8 camera frame


@dataclass
class Host:
    """One side of the link: its network namespace, its end of the veth and its address."""

    netns: str
    link: str
    address: str

    def command(self, *argv: str) -> list[str]:
        """`argv` run inside this host's namespace (ip execs it: the pid stays the same)."""
        return ['ip', 'netns', 'exec', self.netns, *argv]

    def rx_bytes(self) -> int:
        """Bytes its end of the link has received (the kernel's counter)."""
        result = ip('-n', self.netns, '-s', '-j', 'link', 'show', 'dev', self.link)
        return int(json.loads(result.stdout)[0]['stats64']['rx']['bytes'])

    def link_up(self) -> bool:
        result = ip('-n', self.netns, '-j', 'link', 'show', 'dev', self.link)
        return json.loads(result.stdout)[0]['operstate'] == 'UP'


def ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=20, check=True)


def netns_missing() -> str | None:
    if os.geteuid() != 0:
        return 'creating network namespaces (ip netns add) needs root; CI runs this test as root'
    if shutil.which('ip') is None:
        return "iproute2's ip is not installed (apt-get install iproute2)"
    return None


def skip_for(reason: str) -> None:
    if os.environ.get('DELFLY_REQUIRE_NETNS'):
        pytest.fail(f'this test must run here (DELFLY_REQUIRE_NETNS is set): {reason}')
    pytest.skip(reason)


@pytest.fixture
def two_hosts() -> Iterator[tuple[Host, Host]]:
    """A vehicle and a ground station namespace, joined by a veth pair on 10.213.0.0/30.

    The names carry the pid and a random tag, so parallel runs never share one; the veth is
    made with both ends already inside the namespaces (no interface ever on the host), and
    deleting the namespaces deletes it, on success or failure."""
    missing = netns_missing()
    if missing:
        skip_for(missing)
    tag = f'{os.getpid()}{uuid.uuid4().hex[:3]}'
    vehicle = Host(f'dfv{tag}', f'dfv{tag}', '10.213.0.1')
    ground = Host(f'dfg{tag}', f'dfg{tag}', '10.213.0.2')
    made: list[str] = []
    try:
        try:
            for host in (vehicle, ground):
                ip('netns', 'add', host.netns)
                made.append(host.netns)
            ip(
                'link',
                'add',
                vehicle.link,
                'netns',
                vehicle.netns,
                'type',
                'veth',
                'peer',
                'name',
                ground.link,
                'netns',
                ground.netns,
            )
            for host in (vehicle, ground):
                ip('-n', host.netns, 'address', 'add', f'{host.address}/30', 'dev', host.link)
                ip('-n', host.netns, 'link', 'set', 'lo', 'up')
                ip('-n', host.netns, 'link', 'set', host.link, 'up')
        except subprocess.CalledProcessError as exc:
            skip_for(f'cannot make network namespaces here: {exc.stderr.strip()}')
        # A participant made while the link is young loses it for good: by hand here,
        # processes started right after `link set up` got no frame across in 9 of 12 trials
        # (discovery traffic only), 0.5 s later 3 of 3 did, 1-2 s later 8 of 8. The cause is
        # not pinned down (operstate says UP at once); the graphs start 1 s after it does.
        deadline = time.monotonic() + 10.0
        while not (vehicle.link_up() and ground.link_up()):
            assert time.monotonic() < deadline, 'the veth pair never came up'
            time.sleep(0.05)
        time.sleep(1.0)
        yield vehicle, ground
    finally:
        for netns in made:
            subprocess.run(['ip', 'netns', 'delete', netns], capture_output=True, check=False)


def discovery_env(tmp: Path, discovery: str, peer: Host) -> dict[str, str]:
    """What each machine sets for discovery on a real network (the README says the same).

    The test's own domain, and either SUBNET (not the LOCALHOST that the root conftest sets
    for every other test): participants find each other by multicast over the link; or
    LOCALHOST with the other machine in ROS_STATIC_PEERS: no multicast leaves the machine, the
    peer is asked directly (LOCALHOST alone lets no frame cross; the measured counts are in
    docs/results.md, "Figures the code points to").

    Fast DDS's default transports (UDPv4 and shared memory) are kept, as on two machines,
    although both namespaces share one /dev/shm: the frames that arrived came over the veth
    (their bytes crossed it: docs/results.md), so shared memory is not used between the
    namespaces. If a Fast DDS release starts to, the byte count at the end of the test fails;
    then FASTDDS_BUILTIN_TRANSPORTS=UDPv4 is the fix."""
    env = {'ROS_DOMAIN_ID': os.environ['ROS_DOMAIN_ID'], 'TMPDIR': str(tmp)}
    if discovery == 'multicast':
        return {**env, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    assert discovery == 'static peers'
    return {**env, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': peer.address}


def in_namespace(graph: RunningGraph, host: Host) -> RunningGraph:
    """Every process of the (not yet started) graph runs inside the host's namespace."""
    for spec in graph.spec.processes:
        spec.command = host.command(*spec.command)
    return graph


@pytest.fixture
def probes() -> Iterator[list[subprocess.Popen]]:
    """The probes a test started; one still running when it ends (it failed) is killed."""
    started: list[subprocess.Popen] = []
    yield started
    for probe in started:
        if probe.poll() is None:
            probe.kill()
            probe.wait()


def echo(
    probes: list[subprocess.Popen],
    host: Host,
    env: dict[str, str],
    interface: str,
    topic: str,
    count: int,
) -> subprocess.Popen:
    """A ros_peer echo inside the host's namespace (its JSON lines on stdout)."""
    probe = subprocess.Popen(
        host.command(sys.executable, str(PEER), 'echo', interface, topic, str(count), '60'),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **env},
    )
    probes.append(probe)
    return probe


def received(probe: subprocess.Popen, what: str, logs: Callable[[], str]) -> list[dict]:
    """The messages a probe printed; a clear failure with the graphs' output if it timed out."""
    try:
        out, err = probe.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        probe.kill()
        out, err = probe.communicate()
    assert probe.returncode == 0, (
        f'{what}: code {probe.returncode}\n{err[-2000:]}\n{logs()[-4000:]}'
    )
    return [json.loads(line) for line in out.splitlines() if line.startswith('{')]


@pytest.mark.parametrize('discovery', ['multicast', 'static peers'])
def test_vehicle_and_ground_station_on_two_hosts(two_hosts, probes, tmp_path, discovery) -> None:
    vehicle, ground = two_hosts
    vehicle_env = discovery_env(tmp_path, discovery, peer=ground)
    station_env = discovery_env(tmp_path, discovery, peer=vehicle)
    processes = learning_processes(tmp_path / 'models', sim={'seed': 3})
    station_nodes, (sim,) = processes[:-1], processes[-1:]
    histogram = station_nodes[0]
    assert (histogram['name'], sim['name']) == ('histogram', 'sim')
    # 2 s, not the 30 s default: the learner estimates once the dictionary is frozen.
    histogram['parameters'][-1]['in_flight_seconds'] = 2.0
    vehicle_graph = in_namespace(
        RunningGraph([sim], tmp_path / 'vehicle', env=vehicle_env), vehicle
    )
    station_graph = in_namespace(
        RunningGraph(station_nodes, tmp_path / 'ground', env=station_env), ground
    )

    def logs() -> str:
        return vehicle_graph.log() + station_graph.log()

    with vehicle_graph, station_graph:
        estimates = echo(
            probes,
            ground,
            station_env,
            'delfly_ssl_msgs/msg/DistanceEstimateArray',
            'distance/estimates',
            5,
        )
        commands = echo(probes, vehicle, vehicle_env, 'geometry_msgs/msg/Twist', 'cmd_vel', 5)
        # Images crossed from the vehicle, estimates were made on the ground station.
        for array in received(estimates, 'estimates on the ground station', logs):
            assert array['learner'] == 'knn_clustered'
            assert {e['region'] for e in array['estimates']} >= {'front', 'left'}
        # cmd_vel crossed from the ground station's avoidance to the vehicle.
        twists = received(commands, 'cmd_vel on the vehicle', logs)
        assert len(twists) >= 5
        for twist in twists:
            assert math.isfinite(twist['linear']['x']) and math.isfinite(twist['angular']['z'])
        # ... and the simulator flies by it: its diagnostics say so (every node publishes
        # diagnostics, the ground station's too: the simulator's status is picked out).
        diagnostics = echo(
            probes, vehicle, vehicle_env, 'diagnostic_msgs/msg/DiagnosticArray', 'diagnostics', 15
        )
        statuses = [
            status
            for array in received(diagnostics, 'diagnostics on the vehicle', logs)
            for status in array['status']
            if status['name'].endswith(': simulator')
        ]
        assert statuses, logs()[-3000:]
        assert statuses[-1]['message'] == 'cmd_vel control', statuses[-1]
        assert 'switched to cmd_vel control' in vehicle_graph.log()
        for graph, nodes in ((vehicle_graph, [sim]), (station_graph, station_nodes)):
            for node in nodes:
                assert graph.alive(node['name']), (node['name'], logs()[-3000:])
        # The frames travelled over the link (UDP), not through shared memory: the ground
        # station's end received far more than the frames the learner needed.
        assert ground.rx_bytes() > 30 * FRAME_BYTES
