"""The discovery daemon: one hidden node that stays in the graph, so a verb gets the graph at
once instead of discovering it (cli/daemon_client.py says where it listens and how it is
started; `delfly daemon start|stop|status`).

All rclpy work happens on the main thread, which spins the node's executor: the socket
server's threads only queue requests and wait for their answers, and a guard condition
wakes the executor when one arrives. A graph request is answered from the node's discovery
database, with how long the daemon has been up (`age`) and how long the graph has not
changed (`stable_for`; the fingerprint is taken every FINGERPRINT_PERIOD_S), which the
client uses to tell a warm, settled graph from one that is still being discovered.
Parameter requests run as ParameterCall state machines on a parameter client per node,
kept for the next request. The daemon stops on `stop`, SIGTERM/SIGINT, or after the idle
timeout without a request, and removes its socket.

    python -m delfly_bringup.cli.daemon --socket PATH [--idle-timeout S]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import signal
import socketserver
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from rclpy.parameter_client import AsyncParameterClient

from delfly_bringup.cli.daemon_client import PROTOCOL, code_stamp, daemon_key
from delfly_bringup.cli.graph_query import ParameterCall, fingerprint, snapshot
from delfly_bringup.cli.ros_tool import RosTool

FINGERPRINT_PERIOD_S = 0.2
ANSWER_TIMEOUT_S = 120.0  # a handler thread gives up on its request after this


@dataclass
class _Job:
    message: dict[str, Any]
    done: threading.Event = field(default_factory=threading.Event)
    answer: dict[str, Any] = field(default_factory=dict)
    call: ParameterCall | None = None


class Daemon:
    """The node, its executor and the jobs the socket threads hand it."""

    def __init__(self, idle_timeout: float) -> None:
        self.tool = RosTool(0.0, name='_delfly_daemon', signals=False)
        self.context, self.node, self.executor = (
            self.tool.context,
            self.tool.node,
            self.tool.executor,
        )
        self.jobs: queue.SimpleQueue[_Job] = queue.SimpleQueue()
        self.wake = self.node.create_guard_condition(lambda: None)
        self.started = time.monotonic()
        self.code = code_stamp()  # of the code this process runs, from its start
        self.last_request = self.started
        self.idle_timeout = idle_timeout
        self.stopping = False
        self.clients: dict[str, AsyncParameterClient] = {}
        self._known: tuple[object, ...] = ()
        self._changed = self.started
        self._next_fingerprint = self.started

    # -- called from the socket threads ---------------------------------------------------------

    def submit(self, message: dict[str, Any]) -> dict[str, Any]:
        """Queue a request for the executor thread and wait for its answer."""
        self.last_request = time.monotonic()
        if message.get('op') == 'ping':
            return self._ping()
        job = _Job(message)
        self.jobs.put(job)
        self.wake.trigger()
        if not job.done.wait(ANSWER_TIMEOUT_S):
            return {'error': 'the daemon did not answer in time', 'kind': 'daemon'}
        return job.answer

    def _ping(self) -> dict[str, Any]:
        return {
            'protocol': PROTOCOL,
            'pid': os.getpid(),
            'key': daemon_key(),
            'domain': os.environ.get('ROS_DOMAIN_ID', '0') or '0',
            'discovery_range': os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', ''),
            'age': time.monotonic() - self.started,
            'code': self.code,
        }

    # -- the executor thread --------------------------------------------------------------------

    def _client(self, target: str) -> AsyncParameterClient:
        client = self.clients.get(target)
        if client is None:
            client = self.clients[target] = AsyncParameterClient(self.node, target)
        return client

    def _begin(self, job: _Job) -> None:
        message = job.message
        op = message.get('op')
        if op == 'stop':
            self.stopping = True
            self._finish(job, {'stopped': True})
        elif op == 'graph':
            answer = snapshot(self.node, message.get('node'), message.get('topic'))
            now = time.monotonic()
            answer.update(age=now - self.started, stable_for=now - self._changed)
            self._finish(job, answer)
        elif op == 'param':
            target = str(message.get('node', ''))
            job.call = ParameterCall(
                self._client(target),
                target,
                str(message.get('call', '')),
                dict(message.get('request') or {}),
                float(message.get('timeout', 10.0)),
            )
            self._advance(job)
        else:
            self._finish(job, {'error': f'unknown request {op!r}', 'kind': 'daemon'})

    def _advance(self, job: _Job) -> bool:
        assert job.call is not None
        answer = job.call.step()
        if answer is None:
            return False
        self._finish(job, answer)
        return True

    @staticmethod
    def _finish(job: _Job, answer: dict[str, Any]) -> None:
        job.answer = answer
        job.done.set()

    def _watch_graph(self, now: float) -> None:
        if now < self._next_fingerprint:
            return
        self._next_fingerprint = now + FINGERPRINT_PERIOD_S
        current = fingerprint(self.node)
        if current != self._known:
            self._known = current
            self._changed = now

    def run(self) -> None:
        """Spin until stopped, idle for too long, or the context is shut down."""
        waiting: list[_Job] = []
        while not self.stopping and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05 if waiting else FINGERPRINT_PERIOD_S)
            now = time.monotonic()
            self._watch_graph(now)
            while True:
                try:
                    job = self.jobs.get_nowait()
                except queue.Empty:
                    break
                self._begin(job)
                if not job.done.is_set():
                    waiting.append(job)
            waiting = [job for job in waiting if not self._advance(job)]
            if not waiting and now - self.last_request > self.idle_timeout:
                print(f'idle for {self.idle_timeout:g} s: stopping', flush=True)
                break

    def close(self) -> None:
        self.tool.close()


class _Handler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        daemon: Daemon = self.server.daemon  # type: ignore[attr-defined]
        try:
            line = self.rfile.readline(1 << 20)
            message = json.loads(line)
            if not isinstance(message, dict):
                raise ValueError('not an object')
            answer = daemon.submit(message)
        except ValueError as exc:
            answer = {'error': f'bad request: {exc}', 'kind': 'daemon'}
        with contextlib.suppress(OSError):
            self.wfile.write(json.dumps(answer).encode() + b'\n')


class _Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True


def serve(path: Path, idle_timeout: float) -> int:
    """Run the daemon on `path` until it stops; exit status."""
    daemon = Daemon(idle_timeout)
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    server = _Server(str(path), _Handler)
    os.chmod(path, 0o600)
    server.daemon = daemon  # type: ignore[attr-defined]
    thread = threading.Thread(target=server.serve_forever, name='daemon-socket', daemon=True)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        daemon.stopping = True

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    thread.start()
    print(f'delfly daemon {os.getpid()}: {daemon_key()} on {path}', flush=True)
    try:
        daemon.run()
    finally:
        server.shutdown()
        server.server_close()
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        daemon.close()
    print('stopped', flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='delfly daemon (process)')
    parser.add_argument('--socket', type=Path, required=True)
    parser.add_argument('--idle-timeout', type=float, default=7200.0)
    args = parser.parse_args(argv)
    return serve(args.socket, args.idle_timeout)


if __name__ == '__main__':
    sys.exit(main())
