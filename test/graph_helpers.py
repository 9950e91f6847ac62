"""Helpers of the integration tests: run real nodes as separate processes with the project's
own launcher, and talk to them from this process over real DDS."""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from delfly_bringup.graph import Graph, parse_graph
from delfly_bringup.launcher import Launcher
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor


class RunningGraph:
    """A graph (its processes as the YAML layout, or a loaded graph file) started in a
    background launcher thread."""

    def __init__(
        self, processes: list[dict[str, Any]] | Graph, log_dir: Path, **graph: Any
    ) -> None:
        if isinstance(processes, Graph):
            self.spec = processes
        else:
            self.spec = parse_graph({'processes': processes, **graph}, log_dir / 'graph.yaml')
        self.output = io.StringIO()
        self.launcher = Launcher(self.spec, log_dir=log_dir, output=self.output, colour=False)
        self.status: int | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.status = self.launcher.run(install_signal_handlers=False)

    def __enter__(self) -> RunningGraph:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self.stop()

    def stop(self, timeout: float = 30.0) -> int | None:
        """Stop every process (SIGINT, then harder) and wait for the launcher."""
        self.launcher.request_stop('test finished')
        self._thread.join(timeout)
        return self.status

    def pid(self, name: str) -> int:
        """The current pid of one process of the graph."""
        for child in self.launcher.children:
            if child.spec.name == name and child.popen is not None:
                return child.popen.pid
        raise KeyError(name)

    def alive(self, name: str) -> bool:
        for child in self.launcher.children:
            if child.spec.name == name and child.popen is not None:
                return child.popen.poll() is None
        return False

    def log(self) -> str:
        return self.output.getvalue()


class Probe:
    """A node of the test process, in its own context, to publish, subscribe and call."""

    def __init__(self, name: str = 'integration_probe') -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def collect(self, message_type: type, topic: str, qos: Any) -> list:
        """Subscribe; received messages are appended to the returned list."""
        received: list = []
        self.node.create_subscription(message_type, topic, received.append, qos)
        return received

    def spin_until(self, condition: Callable[[], bool], timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not condition():
            self.executor.spin_once(timeout_sec=0.05)
        return bool(condition())

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, timeout=seconds)

    def call(
        self,
        service_type: type,
        name: str,
        request: Any,
        timeout: float = 30.0,
        resend_after: float | None = None,
    ) -> Any:
        """Call a service; `resend_after` s without an answer sends the request again (for
        an idempotent one: a service that has just appeared may not have matched its reply
        to this client yet, and that first answer is lost)."""
        client = self.node.create_client(service_type, name)
        assert self.spin_until(client.service_is_ready, timeout), f'{name} never appeared'
        deadline = time.monotonic() + timeout
        while True:
            future = client.call_async(request)
            left = deadline - time.monotonic()
            wait = left if resend_after is None else min(resend_after, left)
            if self.spin_until(future.done, max(wait, 0.0)):
                return future.result()
            assert time.monotonic() < deadline, f'{name} did not answer'

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def diagnostic_values(array: Any) -> dict[str, dict[str, str]]:
    """{status name: {key: value}} of a DiagnosticArray."""
    return {status.name: {kv.key: kv.value for kv in status.values} for status in array.status}


CONFIG = '$(find-pkg-share delfly_ssl_learner)/config'


def learning_processes(
    model_dir: Path,
    sim: dict[str, Any],
    view: dict[str, Any] | None = None,
    avoidance: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """The simulated learning graph (histogram, proximity, learner, avoidance, then the sim),
    with the installed configs, the learner and the histogram node's in-flight dictionary
    saving into `model_dir` and nothing autoloaded;
    `view` (its parameters) adds the live view first."""

    def node(name: str, executable: str, extra: dict[str, Any] | None = None) -> dict:
        parameters: Any = f'{CONFIG}/{name}.yaml'
        if extra:
            parameters = [parameters, extra]
        return {
            'name': name,
            'package': 'delfly_ssl_learner',
            'executable': executable,
            'parameters': parameters,
        }

    processes = [
        # The in-flight dictionary is saved beside the model, in the test's folder.
        node('histogram', 'histogram_node', {'dictionary_directory': str(model_dir)}),
        node('proximity', 'proximity_node'),
        node('learner', 'learner_node', {'model_directory': str(model_dir), 'autoload': False}),
        node('avoidance', 'avoidance_node', avoidance),
        {
            'name': 'sim',
            'package': 'delfly_sim_bridge',
            'executable': 'sim_node',
            'parameters': {'use_sim_time': False, **sim},
        },
    ]
    if view is not None:
        processes.insert(
            0,
            {
                'name': 'view',
                'package': 'delfly_bringup',
                'executable': 'view_node',
                'parameters': view,
            },
        )
    return processes
