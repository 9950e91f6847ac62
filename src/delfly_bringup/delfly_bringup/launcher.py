"""Run a validated graph: one OS process per entry, logs streamed with a prefix, clean stop.

Each child runs in its own session (process group), so a terminal Ctrl-C reaches only the
launcher, which then stops the children in a fixed order of escalation: SIGINT to every
group (rclpy nodes shut down cleanly on it), SIGTERM after the graph's grace period,
SIGKILL after `term_timeout` more. A second Ctrl-C skips the waiting.

A ROS node starts with SIGINT ignored (Python then installs no KeyboardInterrupt handler),
so a stop during its imports prints no traceback; it gets the SIGINT as soon as its own
handler is installed (run_node; seen in /proc/<pid>/status), or SIGTERM, which ends a
still-importing Python silently, after the grace period. A node that exits with EXIT_CONFIG
refused its parameters: it is not respawned, and a required one fails the graph.

Exit status of `run()`: 0 after a requested stop (signal, --duration) or when every process
ended with status 0; 1 when a required process exited or was not running when the graph was
stopped (waiting for a respawn), a shutdown_on_exit process failed, or a process could not
be started.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import IO, Any

import yaml
from delfly_runtime.exit_status import EXIT_CONFIG

from delfly_bringup.graph import Graph, ProcessSpec

COLOURS = ('\033[32m', '\033[36m', '\033[33m', '\033[35m', '\033[34m', '\033[91m', '\033[92m')
RESET = '\033[0m'
POLL_INTERVAL = 0.05


def _parent_death_signal(ignore_sigint: bool) -> Callable[[], None] | None:
    """A preexec function that makes Linux send SIGTERM to a child when the launcher dies
    (SIGKILL, crash), so no node outlives it unsupervised, and (`ignore_sigint`) starts
    the child with SIGINT ignored (see the module doc); None elsewhere.

    prctl and signal are resolved here, in the parent, so the child only makes foreign
    calls between fork and exec (no imports, no allocation that could meet a held lock).
    """
    if not sys.platform.startswith('linux'):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
        set_disposition = libc.signal
    except (OSError, AttributeError):
        return None
    set_disposition.restype = ctypes.c_void_p
    set_disposition.argtypes = (ctypes.c_int, ctypes.c_void_p)
    pr_set_pdeathsig = 1
    signum = int(signal.SIGTERM)
    sigint = int(signal.SIGINT)
    sig_ign = ctypes.c_void_p(1)

    def set_parent_death_signal() -> None:
        prctl(pr_set_pdeathsig, signum, 0, 0, 0)
        if ignore_sigint:
            set_disposition(sigint, sig_ign)

    return set_parent_death_signal


PARENT_DEATH_SIGNAL = _parent_death_signal(ignore_sigint=False)
NODE_START = _parent_death_signal(ignore_sigint=True)


def catches_sigint(pid: int) -> bool:
    """Whether the process has a SIGINT handler installed (SigCgt in /proc/<pid>/status);
    True when that cannot be read (then a SIGINT is sent at once, as before)."""
    try:
        with open(f'/proc/{pid}/status', encoding='ascii') as status:
            for line in status:
                if line.startswith('SigCgt:'):
                    return bool(int(line.split()[1], 16) >> (int(signal.SIGINT) - 1) & 1)
    except (OSError, ValueError, IndexError):
        return True
    return True


def default_log_dir() -> Path:
    """A fresh folder under ROS_LOG_DIR (or $ROS_HOME/log, ~/.ros/log), like ros2 launch."""
    base = os.environ.get('ROS_LOG_DIR')
    if not base:
        home = os.environ.get('ROS_HOME') or str(Path.home() / '.ros')
        base = str(Path(home) / 'log')
    stamp = datetime.now().strftime('%Y-%m-%d-%H-%M-%S')
    return Path(base).expanduser() / f'delfly_launch_{stamp}_{os.getpid()}'


def _write_params_file(
    path: Path, node_key: str, parameters: dict[str, Any], unwritten: dict[Path, str] | None
) -> Path:
    """A standard ROS params file: `{node_key: {ros__parameters: parameters}}`; with
    `unwritten` (launch --print) its text goes there instead of to the disk."""
    text = yaml.safe_dump({node_key: {'ros__parameters': parameters}}, default_flow_style=False)
    if unwritten is not None:
        unwritten[path] = text
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding='utf-8')
    return path


def node_fqn(spec: ProcessSpec) -> str:
    """Fully qualified node name of a ROS process: /namespace/node name."""
    return f'{spec.namespace.rstrip("/")}/{spec.ros_name}'


def build_command(
    spec: ProcessSpec, graph: Graph, params_dir: Path, unwritten: dict[Path, str] | None = None
) -> list[str]:
    """The full argv of a process; for a ROS node it writes the generated params files (with
    `unwritten`: puts their text there, writing nothing, for `launch --print`).

    Parameter precedence (last wins): graph use_sim_time, the node's params files, its
    inline parameters, then `--set` overrides. rcl orders parameters by the position of
    each node key's first appearance, and `-p k:=v` lands under the `/**` key, which the
    graph file already placed first: `-p` would lose against a node-specific key such as
    `/**/learner` in a package config file. So the graph-wide values use `/**` (lowest),
    and the inline parameters and `--set` overrides go, in that order, into one last file
    keyed by the node's full name.
    """
    command = list(spec.command)
    if not spec.is_ros_node:
        return command
    if spec.members:  # composed (compose.py): each node's own arguments after its module
        from delfly_bringup.compose import COMPOSABLE, member_arguments

        for member in spec.members:
            tail = build_command(member, graph, params_dir, unwritten)[len(member.command) :]
            module = COMPOSABLE[(member.package, member.executable)]
            command += member_arguments(module, [*member.command[1:], *tail])
        return command
    command += ['--ros-args', '-r', f'__node:={spec.ros_name}', '-r', f'__ns:={spec.namespace}']
    if graph.use_sim_time is not None:
        path = params_dir / f'{spec.name}.graph.yaml'
        _write_params_file(path, '/**', {'use_sim_time': graph.use_sim_time}, unwritten)
        command += ['--params-file', str(path)]
    for path in spec.params_files:
        command += ['--params-file', str(path)]
    own = {**spec.parameters, **spec.overrides}
    if own:
        path = _write_params_file(params_dir / f'{spec.name}.yaml', node_fqn(spec), own, unwritten)
        command += ['--params-file', str(path)]
    for source, target in spec.remappings:
        command += ['-r', f'{source}:={target}']
    return command + list(spec.ros_arguments)


def describe_status(returncode: int) -> str:
    """'code 3' or 'signal SIGSEGV' for a Popen return code."""
    if returncode < 0:
        try:
            return f'signal {signal.Signals(-returncode).name}'
        except ValueError:
            return f'signal {-returncode}'
    return f'code {returncode}'


@dataclass
class _Child:
    spec: ProcessSpec
    argv: list[str]
    colour: str
    popen: subprocess.Popen[bytes] | None = None
    log: IO[str] | None = None
    readers: list[threading.Thread] = field(default_factory=list)
    starts: int = 0
    restart_at: float | None = None
    last_status: int | None = None
    sigint_pending: bool = False  # asked to stop while SIGINT was still ignored


class Launcher:
    """Starts, supervises and stops the processes of one graph."""

    def __init__(
        self,
        graph: Graph,
        log_dir: Path | None = None,
        output: IO[str] | None = None,
        colour: bool | None = None,
        duration: float | None = None,
        term_timeout: float = 2.0,
        progress: float | None = None,
    ) -> None:
        self.graph = graph
        self.log_dir = Path(log_dir) if log_dir else default_log_dir()
        self.output = output or sys.stdout
        if colour is None:
            colour = self.output.isatty() and 'NO_COLOR' not in os.environ
        self.colour = colour
        self.duration = duration
        self.term_timeout = term_timeout
        self.progress = progress  # s between progress lines while --duration runs
        self.children: list[_Child] = []
        self._lock = threading.Lock()
        self._stop_requests = 0
        self._stop_reason = ''
        self._launch_log: IO[str] | None = None
        width = max(len(p.name) for p in graph.processes)
        self._width = max(width, len('launch'))

    # -- output -----------------------------------------------------------------------------------

    def _emit(self, name: str, colour: str, line: str, log: IO[str] | None) -> None:
        prefix = f'[{name}]'
        with self._lock:
            if self.colour:
                self.output.write(f'{colour}{prefix}{RESET} {line}\n')
            else:
                self.output.write(f'{prefix} {line}\n')
            self.output.flush()
            if log is not None and not log.closed:
                log.write(line + '\n')
                log.flush()

    def say(self, message: str) -> None:
        """A message of the launcher itself, on the console and in launch.log."""
        self._emit('launch', '\033[1m', message, self._launch_log)

    def _pump(self, child: _Child, stream: IO[bytes], log: IO[str]) -> None:
        for raw in iter(stream.readline, b''):
            line = raw.decode('utf-8', errors='replace').rstrip('\r\n')
            self._emit(child.spec.name, child.colour, line, log)
        stream.close()

    # -- process control --------------------------------------------------------------------------

    def _environment(self, spec: ProcessSpec) -> dict[str, str]:
        env = dict(os.environ)
        env['DELFLY_GRAPH'] = self.graph.source.stem  # the learner writes it into its models
        env.update(self.graph.env)
        env.update(spec.env)
        env.setdefault('PYTHONUNBUFFERED', '1')
        env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
        env['ROS_LOG_DIR'] = str(self.log_dir / 'ros')
        return env

    def _start(self, child: _Child) -> bool:
        child.starts += 1
        child.restart_at = None
        child.last_status = None
        if child.log is None:
            child.log = open(self.log_dir / f'{child.spec.name}.log', 'a', encoding='utf-8')  # noqa: SIM115
        child.log.write(f'# start {child.starts}: {" ".join(child.argv)}\n')
        preexec = NODE_START if child.spec.is_ros_node else PARENT_DEATH_SIGNAL
        try:
            child.popen = subprocess.Popen(
                child.argv,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                env=self._environment(child.spec),
                cwd=child.spec.cwd,
                start_new_session=True,
                preexec_fn=preexec,  # noqa: PLW1509 (see _parent_death_signal)
            )
        except OSError as exc:
            self.say(f"cannot start '{child.spec.name}': {exc}")
            child.popen = None
            return False
        child.readers = [
            threading.Thread(target=self._pump, args=(child, stream, child.log), daemon=True)
            for stream in (child.popen.stdout, child.popen.stderr)
        ]
        for reader in child.readers:
            reader.start()
        again = (
            f' (restart {child.starts - 1}/{child.spec.respawn_max})' if child.starts > 1 else ''
        )
        self.say(f"started '{child.spec.name}' pid {child.popen.pid}{again}")
        return True

    def _signal(self, child: _Child, signum: int) -> None:
        if child.popen is None or child.popen.poll() is not None:
            return
        if signum == signal.SIGINT and child.spec.is_ros_node:
            if not catches_sigint(child.popen.pid):
                child.sigint_pending = True  # still importing: sent once it listens
                return
            child.sigint_pending = False
        try:
            os.killpg(child.popen.pid, signum)
        except ProcessLookupError:
            pass

    def _running(self) -> list[_Child]:
        return [c for c in self.children if c.popen is not None and c.popen.poll() is None]

    def _wait_all(self, timeout: float, requests_at_start: int) -> bool:
        deadline = time.monotonic() + timeout
        while self._running() and time.monotonic() < deadline:
            if self._stop_requests > requests_at_start:
                return False
            for child in self._running():
                if child.sigint_pending:
                    self._signal(child, signal.SIGINT)
            time.sleep(POLL_INTERVAL)
        return not self._running()

    def _finish_output(self, child: _Child) -> None:
        for reader in child.readers:
            reader.join(timeout=2.0)

    def stop_all(self) -> None:
        """SIGINT every running child, then SIGTERM after the grace period, then SIGKILL."""
        requests = self._stop_requests
        running = self._running()
        if not running:
            return
        for child in running:
            self._signal(child, signal.SIGINT)
        if self._wait_all(self.graph.grace_period, requests):
            return
        for child in self._running():
            self.say(f"'{child.spec.name}' still running: SIGTERM")
            self._signal(child, signal.SIGTERM)
        if self._wait_all(self.term_timeout, self._stop_requests):
            return
        for child in self._running():
            self.say(f"'{child.spec.name}' still running: SIGKILL")
            self._signal(child, signal.SIGKILL)
        self._wait_all(self.term_timeout, 10**9)

    def request_stop(self, reason: str) -> None:
        """Ask the supervision loop to stop the graph (safe from a signal handler)."""
        self._stop_requests += 1
        if not self._stop_reason:
            self._stop_reason = reason

    def _on_signal(self, signum: int, _frame: object) -> None:
        self.request_stop(signal.Signals(signum).name)

    # -- supervision ------------------------------------------------------------------------------

    def _on_exit(self, child: _Child, status: int, now: float) -> int | None:
        """Handle one child's exit (`status`: its return code); a return value ends the graph
        with that status."""
        child.last_status = status
        self._finish_output(child)
        spec = child.spec
        if status == EXIT_CONFIG:
            what = f"'{spec.name}' refused its configuration (exit {status})"
            if spec.respawn:
                what += '; not respawned (the same parameters would be refused again)'
            if spec.required or spec.shutdown_on_exit:
                self.say(f'{what}: stopping the graph')
                return 1
            self.say(f'{what} (not required)')
            return None
        if spec.respawn and child.starts <= spec.respawn_max:
            self.say(
                f"'{spec.name}' exited with {describe_status(status)}; "
                f'respawning in {spec.respawn_delay:g} s'
            )
            child.restart_at = now + spec.respawn_delay
            return None
        if spec.shutdown_on_exit:
            self.say(f"'{spec.name}' exited with {describe_status(status)}: ending the graph")
            return 0 if status == 0 else 1
        if spec.required:
            gave_up = ' after its last respawn' if spec.respawn else ''
            self.say(
                f"required process '{spec.name}' exited with {describe_status(status)}"
                f'{gave_up}: stopping the graph'
            )
            return 1
        self.say(f"'{spec.name}' exited with {describe_status(status)} (not required)")
        return None

    def _required_down(self) -> int:
        """1 (and why) when a required process is not running as the graph is stopped (it
        is waiting for a respawn: it never came up, or keeps failing), else 0."""
        down = [
            c
            for c in self.children
            if c.spec.required and not c.spec.shutdown_on_exit and c.restart_at is not None
        ]
        for child in down:
            self.say(
                f"required process '{child.spec.name}' was not running "
                f'(last exit: {describe_status(child.last_status or 0)}, '
                f'{child.starts} start(s)): the graph failed'
            )
        return 1 if down else 0

    def _progress_line(self, started: float, now: float, last: float) -> float:
        if self.progress is None or self.duration is None or now - last < self.progress:
            return last
        tick = last + self.progress  # the scheduled moment, so the lines read 10, 20, 30 s
        share = 100.0 * (tick - started) / self.duration
        self.say(f'{tick - started:g}/{self.duration:g} s ({share:.0f}%)')
        return tick

    def _supervise(self) -> int:
        started = time.monotonic()
        last_progress = started
        deadline = None if self.duration is None else started + self.duration
        while True:
            if self._stop_requests:
                self.say(f'{self._stop_reason}: stopping the graph')
                return self._required_down()
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                self.say(f'duration of {self.duration:g} s reached: stopping the graph')
                return self._required_down()
            last_progress = self._progress_line(started, now, last_progress)
            waiting = False
            for child in self.children:
                if child.restart_at is not None:
                    waiting = True
                    if now >= child.restart_at and not self._start(child):
                        return 1
                elif child.popen is not None and child.last_status is None:
                    if (status := child.popen.poll()) is not None:
                        result = self._on_exit(child, status, now)
                        if result is not None:
                            return result
                        waiting = waiting or child.restart_at is not None
                    else:
                        waiting = True
            if not waiting:
                failed = [c.spec.name for c in self.children if c.last_status != 0]
                if failed:
                    self.say(f'all processes ended; failed: {", ".join(failed)}')
                    return 1
                self.say('all processes ended')
                return 0
            time.sleep(POLL_INTERVAL)

    def run(self, install_signal_handlers: bool = True) -> int:
        """Start every process in order, supervise them, stop them all; the exit status."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._launch_log = open(self.log_dir / 'launch.log', 'a', encoding='utf-8')  # noqa: SIM115
        previous = {}
        if install_signal_handlers:
            for signum in (signal.SIGINT, signal.SIGTERM):
                previous[signum] = signal.signal(signum, self._on_signal)
        try:
            self.say(f'graph {self.graph.source}, logs in {self.log_dir}')
            for index, spec in enumerate(self.graph.processes):
                argv = build_command(spec, self.graph, self.log_dir / 'params')
                self.children.append(_Child(spec, argv, COLOURS[index % len(COLOURS)]))
            status = 0
            for child in self.children:
                if self._stop_requests:
                    break
                if not self._start(child):
                    status = 1
                    break
            if status == 0:
                status = self._supervise()
            self.stop_all()
            for child in self.children:
                if child.popen is not None:
                    self._finish_output(child)
                    if child.last_status is None:  # it was stopped by us just now
                        child.last_status = child.popen.returncode
                        if child.last_status not in (0, -signal.SIGINT):
                            self.say(
                                f"'{child.spec.name}' ended with "
                                f'{describe_status(child.last_status)} at shutdown'
                            )
            return status
        finally:
            for child in self.children:
                if child.log is not None:
                    child.log.close()
            self.say('stopped')
            self._launch_log.close()
            for signum, handler in previous.items():
                signal.signal(signum, handler)
