"""The executor every delfly-ssl node spins in: one callback's exception never ends a node.

rclpy's executors re-raise a callback's exception out of `spin()`, which ends the process
(and, for a required node, the launcher's whole graph). `IsolatingExecutor` catches it per
callback, counts it by exception type for the node's diagnostics (`callback_faults(node)`),
logs it throttled (with the traceback the first time per type) and goes on. A service
whose callback raised still answers, with the default (empty, unsuccessful) response.

Threads: callbacks of a node's default callback group run on the spinning thread, one after
the other, with none of the hand-over cost of a thread pool; each other callback group (e.g.
the learner's file I/O group) gets one thread of its own, so blocking work there never delays
the frame path. `make_executor()` builds the executor a node's `executor` parameter names,
which is how the benchmark compares it with rclpy's MultiThreadedExecutor.

Part of the node runtime: `runtime.entry.run_node` spins every node of delfly-ssl in it.
"""

from __future__ import annotations

import collections
import functools
import inspect
import queue
import threading
import time
import traceback
import weakref
from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import CallbackGroup
from rclpy.executors import (
    ConditionReachedException,
    Executor,
    ExternalShutdownException,
    MultiThreadedExecutor,
    ShutdownException,
    TimeoutException,
    TimeoutObject,
)
from rclpy.node import Node
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.task import Future
from rclpy.timer import Timer

from ..core.errors import DelflySslError

EXECUTORS = ('group_threads', 'single_threaded', 'multi_threaded')
EXECUTOR_DESCRIPTION = (
    'group_threads: the default callback group on the spinning thread, one thread per other '
    "group; single_threaded: every callback on one thread; multi_threaded: rclpy's thread "
    'pool (all three catch and count callback exceptions)'
)
LOG_THROTTLE_S = 5.0


class ExecutorChoiceError(DelflySslError, ValueError):
    """The `executor` parameter names no known executor."""


class CallbackFaults:
    """Exceptions raised by one node's callbacks: counted by type, logged throttled per type."""

    def __init__(
        self,
        logger: Any,  # an rclpy logger (anything with .error(str))
        throttle: float = LOG_THROTTLE_S,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self._logger = logger
        self._throttle = throttle
        self._monotonic = monotonic
        self._lock = threading.Lock()
        self._last_logged: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def record(self, error: BaseException, where: str) -> None:
        """Count one exception of a callback (`where` names it) and log it unless logged lately."""
        kind = type(error).__name__
        now = self._monotonic()
        with self._lock:
            count = self.counts[kind] = self.counts.get(kind, 0) + 1
            last = self._last_logged.get(kind)
            due = last is None or now - last >= self._throttle
            if due:
                self._last_logged[kind] = now
        if not due:
            return
        text = f'{where} raised {kind} ({count} so far; the node goes on): {error}'
        if last is None:  # the first of its type: where it came from, once
            text += '\n' + ''.join(traceback.format_exception(error)).rstrip()
        self._logger.error(text)

    @property
    def total(self) -> int:
        """All recorded exceptions of every type."""
        with self._lock:
            return sum(self.counts.values())

    def diagnostic_values(self) -> dict[str, int]:
        """`callback_errors` and one `callback_error_<Type>` per type, for diagnostics."""
        with self._lock:
            counts = dict(self.counts)
        return {
            'callback_errors': sum(counts.values()),
            **{f'callback_error_{kind}': n for kind, n in sorted(counts.items())},
        }


_FAULTS: weakref.WeakKeyDictionary[Node, CallbackFaults] = weakref.WeakKeyDictionary()
_FAULTS_LOCK = threading.Lock()


def callback_faults(node: Node) -> CallbackFaults:
    """The fault record of a node (made on first use; diagnostics read it from here)."""
    with _FAULTS_LOCK:
        faults = _FAULTS.get(node)
        if faults is None:
            faults = _FAULTS[node] = CallbackFaults(node.get_logger())
        return faults


def describe(entity: Any) -> str:
    """'subscription proximity callback ProximityNode._on_range' and the like, for logs."""
    callback = getattr(entity, 'callback', None)
    name = getattr(callback, '__qualname__', None) or type(callback).__name__
    if isinstance(entity, Subscription):
        return f'subscription {entity.topic_name} callback {name}'
    if isinstance(entity, Service):
        return f'service {entity.srv_name} callback {name}'
    if isinstance(entity, Timer):
        return f'timer callback {name}'
    return f'{type(entity).__name__} callback {name}'


def _answering(service: Service, node: Node) -> Callable[[Any, Any], Any]:
    """The service's callback, returning the default response when it raises."""
    callback = service.callback

    @functools.wraps(callback)
    def answer(request: Any, response: Any) -> Any:
        try:
            return callback(request, response)
        except Exception as error:  # any callback bug: counted, logged, the client answered
            callback_faults(node).record(error, describe(service))
            # rclpy 7.1 types Service.srv_type as an unbound TypeVar: no Response to mypy.
            return service.srv_type.Response()  # type: ignore[attr-defined]

    answer.delfly_answering = True  # type: ignore[attr-defined]
    return answer


def _answer_always(service: Service, node: Node) -> None:
    """Make the service answer even when its callback raises (once per service)."""
    callback = service.callback
    if not getattr(callback, 'delfly_answering', False) and not (
        inspect.iscoroutinefunction(callback)
    ):
        service.callback = _answering(service, node)


def _never() -> bool:
    return False


class _GroupThread:
    """One thread that runs the callbacks of one callback group, in order."""

    def __init__(self, name: str) -> None:
        self._queue: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, work: Callable[[], None]) -> None:
        self._queue.put(work)

    def stop(self, timeout: float) -> None:
        self._queue.put(None)
        self._thread.join(timeout)

    def _run(self) -> None:
        while (work := self._queue.get()) is not None:
            work()


class IsolatingExecutor(Executor):
    """Runs callbacks (see the module docstring); an exception in one is counted, not raised."""

    def __init__(self, *, context: Any = None, group_threads: bool = True) -> None:
        super().__init__(context=context)
        self._group_threads = group_threads
        self._threads: dict[CallbackGroup, _GroupThread] = {}
        self._threads_lock = threading.Lock()

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait up to timeout_sec for one ready callback and run (or hand over) it."""
        self._spin_once(timeout_sec, _never)

    def spin_once_until_future_complete(
        self, future: Future, timeout_sec: float | TimeoutObject | None = None
    ) -> None:
        """spin_once that also returns when `future` completes."""
        future.add_done_callback(lambda _: self.wake())
        self._spin_once(timeout_sec, future.done)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop as rclpy's executors do, then end the callback group threads."""
        done = super().shutdown(timeout_sec)
        with self._threads_lock:
            threads, self._threads = list(self._threads.values()), {}
        for thread in threads:
            thread.stop(timeout=1.0 if timeout_sec is None else min(timeout_sec, 1.0))
        return done

    def _spin_once(
        self, timeout_sec: float | TimeoutObject | None, condition: Callable[[], bool]
    ) -> None:
        entity: Any  # rclpy 7.1 returns it as a TypeVar bound by nothing
        try:
            handler, entity, node = self.wait_for_ready_callbacks(timeout_sec, None, condition)
        except (ShutdownException, TimeoutException, ConditionReachedException):
            return
        if isinstance(entity, Service) and node is not None:
            _answer_always(entity, node)
        thread = self._thread_for(entity, node)
        if thread is None:
            self._run(handler, entity, node)
        else:
            thread.submit(functools.partial(self._run, handler, entity, node))

    def _thread_for(self, entity: Any, node: Node | None) -> _GroupThread | None:
        group = getattr(entity, 'callback_group', None)
        if not self._group_threads or node is None or group is None:
            return None
        if group is node.default_callback_group:
            return None
        with self._threads_lock:
            thread = self._threads.get(group)
            if thread is None:
                name = f'callbacks-{len(self._threads) + 1}'
                thread = self._threads[group] = _GroupThread(name)
            return thread

    @staticmethod
    def _run(handler: Any, entity: Any, node: Node | None) -> None:
        handler()
        error = handler.exception()
        if error is not None:
            if node is None:  # a task of create_task(): no node to count it for
                raise error
            callback_faults(node).record(error, describe(entity))


class IsolatingMultiThreadedExecutor(MultiThreadedExecutor):
    """rclpy's thread pool executor, with callback exceptions counted instead of raised.

    The pool reports an exception only after the fact, without its callback, so it is
    counted for the node whose method raised it (service callbacks are wrapped before, so
    they still answer).
    """

    def __init__(self, num_threads: int | None = None, *, context: Any = None) -> None:
        super().__init__(num_threads, context=context)
        # rclpy's pool can hand one task's result back twice (it re-yields pending tasks)
        self._seen: collections.deque[BaseException] = collections.deque(maxlen=64)

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """rclpy's spin_once; an exception that a callback raised is recorded once."""
        for node in self.get_nodes():
            for service in node.services:
                _answer_always(service, node)
        try:
            super().spin_once(timeout_sec)
        except ExternalShutdownException:
            raise
        except Exception as error:  # raised by a callback run on the pool
            nodes = self.get_nodes()
            if not nodes:
                raise
            if any(seen is error for seen in self._seen):
                return
            self._seen.append(error)
            callback_faults(_node_of(error, nodes)).record(error, 'a callback')


def _node_of(error: BaseException, nodes: list[Node]) -> Node:
    """The node whose method raised (the innermost `self` that is one of them), else the first."""
    found = nodes[0]
    tb = error.__traceback__
    while tb is not None:
        owner: Any = tb.tb_frame.f_locals.get('self')
        if any(owner is node for node in nodes):
            found = owner
        tb = tb.tb_next
    return found


def make_executor(node: Node, threads: int = 2, context: Any = None) -> Executor:
    """The executor the node's read-only `executor` parameter names (declared here)."""
    if not node.has_parameter('executor'):
        node.declare_parameter(
            'executor',
            EXECUTORS[0],
            ParameterDescriptor(description=EXECUTOR_DESCRIPTION, read_only=True),
        )
    choice = node.get_parameter('executor').value
    if choice == 'group_threads':
        return IsolatingExecutor(context=context)
    if choice == 'single_threaded':
        return IsolatingExecutor(context=context, group_threads=False)
    if choice == 'multi_threaded':
        return IsolatingMultiThreadedExecutor(max(threads, 2), context=context)
    raise ExecutorChoiceError(f'executor must be one of {", ".join(EXECUTORS)}, got {choice!r}')
