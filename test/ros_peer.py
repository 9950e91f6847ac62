"""A second ROS process for cross-process tests: echoes messages or serves a service.

    python ros_peer.py echo delfly_ssl_msgs/msg/NearCollision near_collision 3
        prints each received message as one JSON line, exits after 3
    python ros_peer.py serve delfly_ssl_msgs/srv/SaveModel learner/save 1
        answers requests with success=True and message='served:<path>', exits after 1
        (requests with the path 'ping' are answered and not counted)
    python ros_peer.py echo ... 3 60
        the same with 60 s instead of the default timeout (a slow start-up)

It prints 'READY' once its subscription or service exists, and exits non-zero after a
timeout, so a test never hangs on it.
"""

from __future__ import annotations

import array
import importlib
import json
import sys
import time
from typing import Any

TIMEOUT_S = 30.0
# A request with this path is answered and not counted: a client sends pings until one is
# answered (a service just up may not have matched its reply to the client yet, and that
# first answer is lost), then its real request.
PING = 'ping'


def import_interface(name: str) -> type:
    """'pkg/msg/Type' or 'pkg/srv/Type' -> the generated Python class."""
    package, kind, type_name = name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), type_name)


def message_to_dict(message: Any) -> Any:
    """Plain data (dicts, lists, numbers, strings) of a ROS message, for comparison."""
    if hasattr(message, 'get_fields_and_field_types'):
        return {
            field: message_to_dict(getattr(message, field))
            for field in message.get_fields_and_field_types()
        }
    if isinstance(message, list | tuple | array.array):
        return [message_to_dict(item) for item in message]
    if hasattr(message, 'tolist'):
        return message.tolist()
    return message


def main() -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    mode, interface, name, count = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    timeout = float(sys.argv[5]) if len(sys.argv) > 5 else TIMEOUT_S
    rclpy.init()
    node = rclpy.create_node('ros_peer')
    handled = []
    if mode == 'echo':

        def on_message(message: Any) -> None:
            # default=list: byte fields (e.g. DiagnosticStatus.level) as lists of ints.
            print(json.dumps(message_to_dict(message), default=list), flush=True)
            handled.append(1)

        node.create_subscription(import_interface(interface), name, on_message, 10)
    elif mode == 'serve':

        def on_request(request: Any, response: Any) -> Any:
            response.success = True
            response.message = f'served:{request.path}'
            if request.path != PING:  # a ping proves the reply path; it does not count
                handled.append(1)
            return response

        node.create_service(import_interface(interface), name, on_request)
    else:
        raise SystemExit(f'unknown mode {mode!r}')
    print('READY', flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    while len(handled) < count and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.1)
    # Let a service response leave before the process goes away.
    for _ in range(5):
        executor.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if len(handled) >= count else 3


if __name__ == '__main__':
    sys.exit(main())
