"""The executor every delfly-ssl node spins in: one callback's exception never ends a node.

rclpy's executors re-raise a callback's exception out of `spin()`, which ends the process
(and, for a required node, the launcher's whole graph). `IsolatingExecutor` catches it per
callback, counts it by exception type for the node's diagnostics (`callback_faults(node)`),
logs it throttled (with the traceback the first time per type) and goes on. A service
whose callback raised still answers, with the default (empty, unsuccessful) response. A
start-up callback (`StartUp`: work a node does once after its constructor) that raises is
the one exception: a node half started cannot go on, so it is the node's start-up failure,
and entry.run_node ends the process for the launcher to respawn.

Threads: callbacks of a node's default callback group run on the spinning thread, one after
the other, with none of the hand-over cost of a thread pool; each other callback group (e.g.
the learner's file I/O group) gets one thread of its own, so blocking work there never delays
the frame path. `make_executor()` builds the executor a node's `executor` parameter names,
which is how the benchmark compares it with rclpy's MultiThreadedExecutor.

Part of the node runtime: `entry.run_node` spins every node of delfly-ssl in it.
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
from rclpy.clock import Clock
from rclpy.event_handler import EventHandler
from rclpy.exceptions import InvalidHandle
from rclpy.executors import (
    ConditionReachedException,
    Executor,
    ExternalShutdownException,
    MultiThreadedExecutor,
    ShutdownException,
    TimeoutException,
    TimeoutObject,
)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.task import Future
from rclpy.timer import Timer
from rclpy.utilities import timeout_sec_to_nsec

from .errors import ConfigError

EXECUTORS = ('group_threads', 'single_threaded', 'multi_threaded')
EXECUTOR_DESCRIPTION = (
    'group_threads: the default callback group on the spinning thread, one thread per other '
    "group; single_threaded: every callback on one thread; multi_threaded: rclpy's thread "
    'pool (all three catch and count callback exceptions)'
)
LOG_THROTTLE_S = 5.0
# How often the QoS event handlers (incompatible QoS, liveliness, ...: rclpy makes one per
# publisher and subscription) join the wait: a status change waits for them up to this long.
EVENT_POLL_S = 0.5


class ExecutorChoiceError(ConfigError, ValueError):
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
        self.startup_failure = ''  # the first start-up callback that raised, and why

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

    def record_startup(self, error: BaseException, where: str) -> None:
        """Count an exception out of a start-up callback: the node has failed (one ERROR
        with the traceback; diagnostics turn ERROR; entry.run_node ends the process)."""
        kind = type(error).__name__
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
            first = not self.startup_failure
            if first:
                self.startup_failure = f'{where} raised {kind}: {error}'
        if first:
            trace = ''.join(traceback.format_exception(error)).rstrip()
            self._logger.error(f'start-up failed: {self.startup_failure}\n{trace}')

    @property
    def total(self) -> int:
        """All recorded exceptions of every type."""
        with self._lock:
            return sum(self.counts.values())

    def diagnostic_values(self) -> dict[str, Any]:
        """`callback_errors` and one `callback_error_<Type>` per type, for diagnostics."""
        with self._lock:
            counts = dict(self.counts)
        values: dict[str, Any] = {
            'callback_errors': sum(counts.values()),
            **{f'callback_error_{kind}': n for kind, n in sorted(counts.items())},
        }
        if self.startup_failure:
            values['startup_failure'] = self.startup_failure
        return values


_FAULTS: weakref.WeakKeyDictionary[Node, CallbackFaults] = weakref.WeakKeyDictionary()
_FAULTS_LOCK = threading.Lock()


def callback_faults(node: Node) -> CallbackFaults:
    """The fault record of a node (made on first use; diagnostics read it from here)."""
    with _FAULTS_LOCK:
        faults = _FAULTS.get(node)
        if faults is None:
            faults = _FAULTS[node] = CallbackFaults(node.get_logger())
        return faults


class StartUp:
    """Work a node does once after its constructor (file work, a first load): a start-up
    callback. It runs on the first tick of a wall-clock timer in `callback_group`, or earlier
    when the node calls it (e.g. from the first message that needs it); either way once. An
    exception out of it is not a callback error the node goes on after: it is counted as the
    node's start-up failure (`callback_faults(node).startup_failure`, one ERROR with the
    traceback), diagnostics say ERROR, and `entry.run_node` ends the process with
    EXIT_STARTUP, which the launcher respawns (`respawn`, `respawn_max`)."""

    def __init__(
        self, node: Node, work: Callable[[], None], callback_group: CallbackGroup | None = None
    ) -> None:
        self._node = node
        self._work = work
        self._lock = threading.Lock()
        self.done = False
        self._timer = node.create_timer(0.0, self, callback_group=callback_group, clock=Clock())

    def __call__(self) -> None:
        """Run the work unless it already ran (or failed); never raises."""
        with self._lock:
            if self.done:
                return
            self.done = True
            self._timer.cancel()
            try:
                self._work()
            except Exception as error:  # any: the node cannot go on half started
                where = getattr(self._work, '__qualname__', 'start-up callback')
                callback_faults(self._node).record_startup(error, where)

    @property
    def failed(self) -> bool:
        """Whether the work raised."""
        return bool(callback_faults(self._node).startup_failure)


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


class _Dropping(_GroupThread):
    """Where a callback of a group goes once the executor stops: nowhere (`_discard`)."""

    def __init__(self) -> None:  # no thread
        pass


_DROPPING = _Dropping()


def _discard(handler: Any) -> None:
    """A task that will never run: cancelled, and its coroutine closed (else Python warns at
    exit that it was never awaited)."""
    handler.cancel()
    coroutine = getattr(handler, '_handler', None)
    close = getattr(coroutine, 'close', None)
    if close is not None:
        close()


class IsolatingExecutor(Executor):
    """Runs callbacks (see the module docstring); an exception in one is counted, not raised."""

    def __init__(self, *, context: Any = None, group_threads: bool = True) -> None:
        super().__init__(context=context)
        self._group_threads = group_threads
        self._threads: dict[CallbackGroup, _GroupThread] = {}
        self._threads_lock = threading.Lock()
        self._next_event_poll = 0.0
        self._stopping = False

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
        """End the callback group threads (what runs or is queued on one finishes, within the
        timeout; nothing new is handed to them), then stop as rclpy's executors do. In this
        order because rclpy's shutdown destroys the guard condition that a callback's task
        triggers when it begins: a task queued on a group thread then raised InvalidHandle at
        a stop that caught its group busy (a traceback in the node's last lines)."""
        self._stopping = True
        with self._threads_lock:
            threads, self._threads = list(self._threads.values()), {}
        for thread in threads:
            thread.stop(timeout=1.0 if timeout_sec is None else min(timeout_sec, 1.0))
        return super().shutdown(timeout_sec)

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
        elif thread is _DROPPING:
            _discard(handler)
        else:
            thread.submit(functools.partial(self._run, handler, entity, node))

    def _wait_for_ready_callbacks(
        self,
        timeout_sec: float | TimeoutObject | None = None,
        nodes: list[Node] | None = None,
        condition: Callable[[], bool] = _never,
    ) -> Any:
        """rclpy 7.1's `Executor._wait_for_ready_callbacks` (the same ready entities, in the
        same order), with fewer Python steps per wake-up, which were most of a composed
        vehicle's CPU (bench/bench_vehicles.py): the handles are held with their own
        __enter__/__exit__ instead of one contextlib entry each, and the QoS event handlers,
        one Python waitable per publisher and subscription, join the wait every
        EVENT_POLL_S only (their status stays set until taken, so none is lost)."""
        timeout_timer = None
        timeout_nsec = timeout_sec_to_nsec(
            timeout_sec.timeout if isinstance(timeout_sec, TimeoutObject) else timeout_sec
        )
        if timeout_nsec > 0:
            nothing: Any = None  # rclpy's own timeout timer: no callback, no group
            timeout_timer = Timer(
                nothing, nothing, timeout_nsec, self._clock, context=self._context
            )
        can_execute = self.can_execute
        yielded_work = False
        while not yielded_work and not self._is_shutdown and not condition():
            nodes_to_use = self.get_nodes() if nodes is None else nodes
            with self._tasks_lock:
                tasks = list(self._tasks)
            if tasks:
                for task, entity, node in reversed(tasks):
                    if (
                        not task.executing()
                        and not task.done()
                        and (node is None or node in nodes_to_use)
                    ):
                        yielded_work = True
                        yield task, entity, node
                with self._tasks_lock:
                    self._tasks = [t for t in self._tasks if not t[0].done()]
            now = time.monotonic()
            poll_events = now >= self._next_event_poll
            if poll_events:
                self._next_event_poll = now + EVENT_POLL_S
            subscriptions: list[Any] = []
            guards: list[Any] = []
            timers: list[Any] = []
            clients: list[Any] = []
            services: list[Any] = []
            waitables: list[Any] = []
            for node in nodes_to_use:
                subscriptions += [e for e in node.subscriptions if can_execute(e)]
                timers += [e for e in node.timers if can_execute(e)]
                clients += [e for e in node.clients if can_execute(e)]
                services += [e for e in node.services if can_execute(e)]
                waitables += [
                    w
                    for w in node.waitables
                    if (poll_events or not isinstance(w, EventHandler)) and can_execute(w)
                ]
                for gc in node.guards:
                    if can_execute(gc):
                        if gc._executor_triggered:
                            gc.trigger()
                        guards.append(gc)
            if timeout_timer is not None:
                timers.append(timeout_timer)
            guards.append(self._guard)
            guards.append(self._sigint_gc)
            entered: list[Any] = []
            held: list[list[Any]] = [[], [], [], [], []]
            try:
                for index, group in enumerate((subscriptions, clients, services, timers, guards)):
                    for entity in group:
                        try:
                            entity.handle.__enter__()
                        except InvalidHandle:
                            continue
                        entered.append(entity.handle)
                        held[index].append(entity.handle)
                ready_waitables = []
                counts = [len(group) for group in held]
                events = 0
                for waitable in waitables:
                    try:
                        waitable.__enter__()
                    except InvalidHandle:
                        continue
                    entered.append(waitable)
                    ready_waitables.append(waitable)
                    number = waitable.get_num_entities()
                    counts[0] += number.num_subscriptions
                    counts[1] += number.num_clients
                    counts[2] += number.num_services
                    counts[3] += number.num_timers
                    counts[4] += number.num_guard_conditions
                    events += number.num_events
                context: Any = self._context.handle
                context.__enter__()
                entered.append(context)
                wait_set = _rclpy.WaitSet(
                    counts[0], counts[4], counts[3], counts[1], counts[2], events, context
                )
                wait_set.clear_entities()
                for handle in held[0]:
                    wait_set.add_subscription(handle)
                for handle in held[1]:
                    wait_set.add_client(handle)
                for handle in held[2]:
                    wait_set.add_service(handle)
                for handle in held[3]:
                    wait_set.add_timer(handle)
                for handle in held[4]:
                    wait_set.add_guard_condition(handle)
                for waitable in ready_waitables:
                    waitable.add_to_wait_set(wait_set)
                wait_set.wait(timeout_nsec)
                if self._is_shutdown:
                    raise ShutdownException()
                if not self._context.ok():
                    raise ExternalShutdownException()
                subs_ready = set(wait_set.get_ready_entities('subscription'))
                guards_ready = set(wait_set.get_ready_entities('guard_condition'))
                timers_ready = set(wait_set.get_ready_entities('timer'))
                clients_ready = set(wait_set.get_ready_entities('client'))
                services_ready = set(wait_set.get_ready_entities('service'))
                for gc in guards:
                    if gc.handle.pointer in guards_ready:
                        gc._executor_triggered = True
                for node in nodes_to_use:
                    for waitable in node.waitables:
                        if waitable in ready_waitables and waitable.is_ready(wait_set):
                            if waitable.callback_group.can_execute(waitable):
                                handler = self._make_handler(waitable, node, self._take_waitable)
                                yielded_work = True
                                yield handler, waitable, node
            finally:
                for handle in reversed(entered):
                    handle.__exit__(None, None, None)
            for node in nodes_to_use:
                for tmr in node.timers:
                    if tmr.handle.pointer in timers_ready:
                        # rclpy's workaround for cancelled timers (an rcl issue)
                        if tmr.handle.is_timer_ready() and tmr.callback_group.can_execute(tmr):
                            yielded_work = True
                            yield self._make_handler(tmr, node, self._take_timer), tmr, node
                for sub in node.subscriptions:
                    if sub.handle.pointer in subs_ready and sub.callback_group.can_execute(sub):
                        yielded_work = True
                        yield self._make_handler(sub, node, self._take_subscription), sub, node
                for gc in node.guards:
                    if gc._executor_triggered and gc.callback_group.can_execute(gc):
                        yielded_work = True
                        handler = self._make_handler(gc, node, self._take_guard_condition)
                        yield handler, gc, node
                for client in node.clients:
                    if client.handle.pointer in clients_ready:
                        if client.callback_group.can_execute(client):
                            yielded_work = True
                            handler = self._make_handler(client, node, self._take_client)
                            yield handler, client, node
                for srv in node.services:
                    if srv.handle.pointer in services_ready:
                        if srv.callback_group.can_execute(srv):
                            yielded_work = True
                            yield self._make_handler(srv, node, self._take_service), srv, node
            if timeout_nsec == 0 or (
                timeout_timer is not None and timeout_timer.handle.pointer in timers_ready
            ):
                raise TimeoutException()
        if self._is_shutdown:
            raise ShutdownException()
        if condition():
            raise ConditionReachedException()

    def _thread_for(self, entity: Any, node: Node | None) -> _GroupThread | None:
        group = getattr(entity, 'callback_group', None)
        if not self._group_threads or node is None or group is None:
            return None
        if group is node.default_callback_group:
            return None
        with self._threads_lock:
            thread = self._threads.get(group)
            if thread is None and self._stopping:
                return _DROPPING  # no new thread after the stop: the work is dropped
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


def declare_executor_parameter(node: Node) -> str:
    """Declare the node's read-only `executor` parameter (once); its value."""
    if not node.has_parameter('executor'):
        node.declare_parameter(
            'executor',
            EXECUTORS[0],
            ParameterDescriptor(description=EXECUTOR_DESCRIPTION, read_only=True),
        )
    return str(node.get_parameter('executor').value)


def make_executor(node: Node, threads: int = 2, context: Any = None) -> Executor:
    """The executor the node's read-only `executor` parameter names (declared here)."""
    choice = declare_executor_parameter(node)
    if choice == 'group_threads':
        return IsolatingExecutor(context=context)
    if choice == 'single_threaded':
        return IsolatingExecutor(context=context, group_threads=False)
    if choice == 'multi_threaded':
        return IsolatingMultiThreadedExecutor(max(threads, 2), context=context)
    raise ExecutorChoiceError(f'executor must be one of {", ".join(EXECUTORS)}, got {choice!r}')
