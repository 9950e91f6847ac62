"""Repository-wide pytest set-up: keep every test's DDS traffic to itself.

Each pytest process gets its own ROS domain id and localhost-only discovery, and the child
processes that integration tests start inherit both, so parallel runs and other ROS graphs
on the machine neither see nor disturb the tests.
"""

import os

import pytest

os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 200)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')


@pytest.fixture
def context():
    """A private, initialised rclpy context for node tests (nothing else in the process
    shares it), shut down afterwards. The one copy for every package's tests."""
    import rclpy

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def ros_context(context):
    """`context` under the name the sim bridge's tests use."""
    return context


def _within_seconds(call, seconds: float = 20.0):
    """Run `call` in a thread and return (or raise) its outcome; fail instead of hanging."""
    import threading

    outcome = {}

    def run():
        try:
            outcome['value'] = call()
        except BaseException as exc:  # noqa: BLE001 - handed back to the test
            outcome['error'] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f'no answer within {seconds} s (hangs)'
    if 'error' in outcome:
        raise outcome['error']
    return outcome.get('value')


@pytest.fixture
def within_seconds():
    """`within_seconds(call, seconds)`: a hang (a FIFO read, a deadlock) fails the test."""
    return _within_seconds
