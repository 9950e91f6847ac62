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
