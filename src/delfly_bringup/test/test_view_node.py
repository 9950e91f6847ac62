"""The view node over real DDS in a private context: markers for RViz only while someone
subscribes, the camera left alone without a client, bad input counted, its page served over a
real socket, and a port in use refused with a reason."""

import json
import math
import urllib.error
import urllib.request

import pytest
from delfly_bringup.view.view_node import ViewNode, ViewStartError
from delfly_runtime.qos import RELIABLE
from rclpy.parameter import Parameter
from view_harness import Harness, estimates, odom
from visualization_msgs.msg import MarkerArray

from delfly_ssl_msgs.msg import NearCollision

pytestmark = pytest.mark.node

LAZY = ('camera/image_raw', 'distance/estimates', 'diagnostics', 'ground_truth/range')


def test_markers_only_while_someone_subscribes_and_the_camera_untouched(context, tmp_path) -> None:
    harness = Harness(context, tmp_path, markers=True)
    try:
        harness.fly(5)
        harness.near.publish(NearCollision(trigger_distance=0.5, speed=0.55))
        assert harness.spin_until(lambda: len(harness.node.scene.near_collisions) == 1)
        harness.spin_until(lambda: False, timeout=0.5)  # five scene periods, nobody listening
        assert harness.node.counts['markers'] == 0
        # Nobody watches: the view subscribes only what the scene keeps as history.
        for topic in (*LAZY, 'learner/status'):
            assert harness.probe.count_subscribers(topic) == 0, topic
        received = []
        harness.probe.create_subscription(MarkerArray, 'view/markers', received.append, RELIABLE)
        # An RViz wants the markers: the estimate rays need the estimates, not the camera.
        assert harness.spin_until(lambda: harness.estimates.get_subscription_count() > 0)
        assert harness.probe.count_subscribers('camera/image_raw') == 0
        harness.spin_until(lambda: False, timeout=0.3)  # the new link matched at both ends
        harness.estimates.publish(estimates(1.5, 0.7))
        assert harness.spin_until(lambda: harness.node.counts['estimates'] == 1)
        assert harness.spin_until(
            lambda: len(received) >= 1 and len(received[-1].markers[1].points) == 4
        )
        markers = {m.ns: m for m in received[-1].markers}
        assert len(markers['trajectory'].points) == 5
        assert markers['trajectory'].points[-1].x == pytest.approx(0.9)
        assert len(markers['rays'].points) == 4  # front and left, from the last pose
        assert len(markers['near_collisions'].points) == 1
        assert 'room' not in markers  # no simulator asked (sim_node ''): no walls invented
    finally:
        harness.close()


def test_markers_are_off_by_default(context, tmp_path) -> None:
    harness = Harness(context, tmp_path)
    try:
        assert harness.probe.count_publishers('view/markers') == 0
    finally:
        harness.close()


def test_bad_poses_are_counted_and_the_view_keeps_drawing(context, tmp_path) -> None:
    harness = Harness(context, tmp_path)
    try:
        harness.fly(2)
        harness.odom.publish(odom(math.nan, 2.0))
        assert harness.spin_until(lambda: harness.node.rejections.counts.get('odom') == 1)
        harness.fly(1)  # the next good pose is drawn
        assert harness.node.scene.trajectory[-1][0] == pytest.approx(0.5)
        assert len(harness.node.scene.trajectory) == 3
    finally:
        harness.close()


def test_page_and_config_are_served_over_http(context, tmp_path) -> None:
    (tmp_path / 'index.html').write_text('<title>ground station</title>')
    harness = Harness(context, tmp_path, web_root=str(tmp_path))
    try:
        base = f'http://127.0.0.1:{harness.node.page.port}'
        with urllib.request.urlopen(f'{base}/config.json', timeout=5) as reply:
            config = json.loads(reply.read())
        assert config['port'] == harness.node.gate.port > 0
        with urllib.request.urlopen(f'{base}/', timeout=5) as reply:
            assert b'ground station' in reply.read()
        with pytest.raises(urllib.error.HTTPError) as missing:
            urllib.request.urlopen(f'{base}/nothing.js', timeout=5)
        assert missing.value.code == 404
        # a DNS-rebinding page reaches 127.0.0.1 under its own name: refused (docs/trust.md)
        forged = urllib.request.Request(f'{base}/config.json', headers={'Host': 'evil.example'})
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(forged, timeout=5)
        assert refused.value.code == 403
    finally:
        harness.close()


def test_unbuilt_page_says_how_to_build_it(context, tmp_path) -> None:
    harness = Harness(context, tmp_path, web_root=str(tmp_path / 'absent'))
    try:
        with pytest.raises(urllib.error.HTTPError) as reply:
            urllib.request.urlopen(f'http://127.0.0.1:{harness.node.page.port}/', timeout=5)
        assert reply.value.code == 503
        assert b'tools/setup builds it' in reply.value.read()
    finally:
        harness.close()


def test_a_port_in_use_is_refused_with_the_reason(context, tmp_path) -> None:
    harness = Harness(context, tmp_path)
    try:
        taken = harness.node.gate.port
        with pytest.raises(ViewStartError, match=f'cannot serve on 127.0.0.1:{taken}'):
            ViewNode(
                context=context,
                parameter_overrides=[
                    Parameter('port', value=taken),
                    Parameter('sim_node', value=''),
                ],
            )
    finally:
        harness.close()
