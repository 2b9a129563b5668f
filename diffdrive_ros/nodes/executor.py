"""
A lean single-threaded executor: one wait set, kept while the nodes' entities stay the same.

rclpy's :class:`~rclpy.executors.SingleThreadedExecutor` (rclpy/executors.py, Jazzy) rebuilds
its entity lists and a new ``_rclpy.WaitSet`` at every wake, wraps every callback in a
coroutine and a ``Task``, and triggers its own guard condition after each callback, which wakes
it once more for nothing: about 0.2 ms of CPU a wake with a default node's entities. A node
ticking at 1 kHz, or following a 500 Hz ``/clock``, pays that on every wake.

:class:`TickExecutor` is a drop-in replacement (``add_node``, ``remove_node``, ``spin``,
``spin_once``, ``spin_until_future_complete``, ``shutdown``) that:

- gathers the timers, subscriptions, services, clients, guard conditions and waitables of its
  nodes only when they change: ``Node.create_*``/``destroy_*``, ``add_waitable``/
  ``remove_waitable`` and ``destroy_node`` call ``Executor.wake`` (rclpy/node.py,
  ``Node._wake_executor``), and ``add_node``/``remove_node`` change the nodes. Either marks the
  lists stale; the next ``spin_once`` gathers them again (:attr:`TickExecutor.rebuilds` counts
  it). The handles are held in use (``Destroyable.__enter__``) between rebuilds, as rclpy holds
  them during one wait, so a handle destroyed meanwhile is freed at the next rebuild, and a
  ``shutdown`` from another thread while a ``spin_once`` is in progress (rclpy's pattern of a
  spinning thread) leaves their release to that ``spin_once``, after its wait;
- keeps one ``_rclpy.WaitSet`` sized for them, cleared and refilled at each wake;
- calls plain callbacks directly, one ready entity per ``spin_once`` as rclpy does (so
  :func:`~diffdrive_ros.nodes.common.run_node` still looks at its signals between callbacks),
  taking data as rclpy's ``Executor._take_*`` do: a timer is called with ``call_timer`` (Jazzy's
  timers take no ``TimerInfo``), a subscription's callback gets the message, or the message and
  its ``MessageInfo``, raw bytes for a raw subscription; a service's response is sent; a client's
  response completes its future; a waitable's (a QoS event handler's) ``execute`` coroutine is
  driven to its end. A callback that is a coroutine (``async def``), or a waitable that awaits,
  goes on as a ``Task`` of rclpy's, resumed as rclpy resumes them. Exceptions from callbacks
  propagate out of ``spin_once``, as with rclpy's executor.

Callback groups are not consulted: with one thread a plain callback always ends before the
next one starts, which is what every group allows. A coroutine callback is the exception: where
rclpy's executor keeps a mutually exclusive group busy while such a task awaits (so a timer's
next call waits for it), this one starts the next call anyway. No node of this package has
an ``async`` callback; a user who runs one on this executor should know it.
"""

from collections import deque
import threading
from types import CoroutineType
from typing import Any, Callable, Deque, Dict, List, Optional, Tuple, Union

from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor, TimeoutObject
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription
from rclpy.task import Future, Task
from rclpy.utilities import timeout_sec_to_nsec
from rclpy.waitable import NumberOfEntities

_WITH_INFO = Subscription.CallbackType.WithMessageInfo


def _never() -> bool:
    return False


class TickExecutor(SingleThreadedExecutor):
    """
    A ``SingleThreadedExecutor`` that keeps its wait set while the entities stay the same.

    :param context: the context, or ``None`` for rclpy's default context.
    """

    def __init__(self, *, context: Any = None) -> None:
        """Create the executor (no wait set until the first ``spin_once``)."""
        self._stale = True  # before the base class: it registers wake() with the context
        #: How many times the entity lists and the wait set were gathered.
        self.rebuilds = 0
        self._held: List[Any] = []
        self._wait_set: Any = None
        self._ready: Deque[Tuple[Callable[[Any], None], Any]] = deque()
        self._tasks_ran = False
        # A spin_once in progress (in any thread) uses the held handles; a shutdown from another
        # thread meanwhile leaves their release to it (else rcl_wait runs on freed entities).
        self._busy = False
        self._busy_lock = threading.Lock()
        self._clear_lists()
        super().__init__(context=context)

    # -- changes ---------------------------------------------------------------------------------

    def wake(self) -> None:
        """Mark the entity lists stale and wake the wait (a node created or destroyed one)."""
        self._stale = True
        super().wake()

    def add_node(self, node: Any) -> bool:
        """
        Add a node whose callbacks this executor runs.

        :param node: the node.
        :returns: True if it was added, False if it was there already.
        """
        self._stale = True
        return super().add_node(node)

    def remove_node(self, node: Any) -> None:
        """
        Stop running a node's callbacks.

        :param node: the node.
        """
        self._stale = True
        super().remove_node(node)

    def shutdown(self, timeout_sec: Optional[float] = None) -> bool:
        """
        Stop executing callbacks and release the wait set and the held handles.

        :param timeout_sec: passed to ``Executor.shutdown``.
        :returns: True if all outstanding callbacks finished.
        """
        done = super().shutdown(timeout_sec)
        if done:
            with self._busy_lock:
                if not self._busy:  # else the spin_once in progress drops them as it ends
                    self._drop()
        return done

    def _drop(self) -> None:
        """Forget the ready entities, the wait set and the entity lists; release the handles."""
        self._ready.clear()
        self._wait_set = None
        self._release()
        self._clear_lists()

    def __del__(self) -> None:
        """Release the held handles (when the executor was never shut down)."""
        self._wait_set = None
        self._release()
        super().__del__()

    # -- spinning --------------------------------------------------------------------------------

    def spin_once(self, timeout_sec: Optional[float] = None) -> None:
        """
        Wait for and execute one callback.

        :param timeout_sec: seconds to wait; forever if ``None`` or negative, not at all if 0.
        :raises ExternalShutdownException: if the context was shut down.
        """
        self._spin_once_impl(timeout_sec)

    def spin_once_until_future_complete(
            self, future: Future,
            timeout_sec: Optional[Union[float, TimeoutObject]] = None) -> None:
        """
        Wait for and execute one callback, or return once ``future`` is done.

        :param future: the future.
        :param timeout_sec: seconds to wait (or rclpy's ``TimeoutObject``).
        """
        future.add_done_callback(self._trigger)
        self._spin_once_impl(timeout_sec, future.done)

    def _trigger(self, _: Any = None) -> None:
        guard = self._guard
        if guard:
            guard.trigger()

    def _spin_once_impl(self, timeout_sec: Optional[Union[float, TimeoutObject]] = None,
                        wait_condition: Callable[[], bool] = _never) -> None:
        with self._busy_lock:
            if self._is_shutdown:
                return
            self._busy = True
        try:
            self._spin_once_busy(timeout_sec, wait_condition)
        finally:
            with self._busy_lock:
                self._busy = False
                if self._is_shutdown:  # shut down meanwhile, from here or another thread
                    self._drop()

    def _spin_once_busy(self, timeout_sec: Optional[Union[float, TimeoutObject]],
                        wait_condition: Callable[[], bool]) -> None:
        ready = self._ready
        if not ready:
            if self._tasks and not self._tasks_ran:
                self._tasks_ran = True
                if self._run_tasks():
                    return
            if wait_condition():
                return
            self._wait(timeout_sec)
            if not ready:
                return
        run, entity = ready.popleft()
        if self._stale and not _alive(entity):
            return  # destroyed by a callback since the wait
        run(entity)

    def _wait(self, timeout_sec: Optional[Union[float, TimeoutObject]]) -> None:
        if not self._context.ok():
            raise ExternalShutdownException()
        if self._stale:
            self._rebuild()
        if self._is_shutdown:  # the guard that would end the wait may be gone already
            return
        wait_set = self._wait_set
        wait_set.clear_entities()
        add = wait_set.add_subscription
        for handle in self._sub_handles:
            add(handle)
        add = wait_set.add_guard_condition
        for handle in self._guard_handles:
            add(handle)
        add = wait_set.add_timer
        for handle in self._timer_handles:
            add(handle)
        add = wait_set.add_client
        for handle in self._client_handles:
            add(handle)
        add = wait_set.add_service
        for handle in self._service_handles:
            add(handle)
        for waitable in self._waitables:
            waitable.add_to_wait_set(wait_set)
        if isinstance(timeout_sec, TimeoutObject):
            timeout_sec = timeout_sec.timeout
        with self._context.handle:
            wait_set.wait(timeout_sec_to_nsec(timeout_sec))
        self._tasks_ran = False
        if self._is_shutdown:
            return
        if not self._context.ok():
            raise ExternalShutdownException()
        ready = self._ready
        for waitable in self._waitables:
            if waitable.is_ready(wait_set):
                ready.append((self._run_waitable, waitable))
        for kind, by_pointer, run in self._kinds:
            for pointer in wait_set.get_ready_entities(kind):
                entity = by_pointer.get(pointer)
                if entity is not None:
                    ready.append((run, entity))

    # -- the entity lists ------------------------------------------------------------------------

    def _clear_lists(self) -> None:
        self._sub_handles: List[Any] = []
        self._guard_handles: List[Any] = []
        self._timer_handles: List[Any] = []
        self._client_handles: List[Any] = []
        self._service_handles: List[Any] = []
        self._waitables: List[Any] = []
        self._kinds: List[Tuple[str, Dict[int, Any], Callable[[Any], None]]] = []

    def _release(self) -> None:
        held, self._held = self._held, []
        for item in held:
            try:
                item.__exit__(None, None, None)
            except InvalidHandle:  # pragma: no cover - a handle is destroyed once released
                pass

    def _hold(self, item: Any) -> bool:
        try:
            item.__enter__()
        except InvalidHandle:  # destroyed already
            return False
        self._held.append(item)
        return True

    def _rebuild(self) -> None:
        """Gather the nodes' entities, hold their handles and size the wait set for them."""
        self._stale = False  # first: a change from another thread meanwhile marks it again
        self.rebuilds += 1
        self._wait_set = None
        self._release()
        self._clear_lists()
        timers: Dict[int, Any] = {}
        subscriptions: Dict[int, Any] = {}
        guards: Dict[int, Any] = {}
        clients: Dict[int, Any] = {}
        services: Dict[int, Any] = {}
        count = NumberOfEntities()
        for node in self.get_nodes():
            for entities, handles, by_pointer in (
                    (node.subscriptions, self._sub_handles, subscriptions),
                    (node.guards, self._guard_handles, guards),
                    (node.timers, self._timer_handles, timers),
                    (node.clients, self._client_handles, clients),
                    (node.services, self._service_handles, services)):
                for entity in entities:
                    if self._hold(entity.handle):
                        handles.append(entity.handle)
                        by_pointer[entity.handle.pointer] = entity
            for waitable in node.waitables:
                if self._hold(waitable):
                    self._waitables.append(waitable)
                    count += waitable.get_num_entities()
        for guard in (self._guard, self._sigint_gc):  # wake the wait only
            if guard is not None and self._hold(guard.handle):
                self._guard_handles.append(guard.handle)
        self._kinds = [(kind, by_pointer, run) for kind, by_pointer, run in (
            ('timer', timers, self._run_timer),
            ('subscription', subscriptions, self._run_subscription),
            ('guard_condition', guards, self._run_guard),
            ('client', clients, self._run_client),
            ('service', services, self._run_service)) if by_pointer]
        with self._context.handle:
            self._wait_set = _rclpy.WaitSet(
                count.num_subscriptions + len(self._sub_handles),
                count.num_guard_conditions + len(self._guard_handles),
                count.num_timers + len(self._timer_handles),
                count.num_clients + len(self._client_handles),
                count.num_services + len(self._service_handles),
                count.num_events,
                self._context.handle)

    # -- dispatch (rclpy/executors.py, Executor._take_* and their _execute) ----------------------

    def _run_timer(self, timer: Any) -> None:
        handle = timer.handle
        if not handle.is_timer_ready():  # rclpy's workaround for cancelled timers
            return
        handle.call_timer()
        self._follow(timer.callback())

    def _run_subscription(self, sub: Any) -> None:
        taken = sub.handle.take_message(sub.msg_type, sub.raw)
        if taken is None:
            return
        if sub._callback_type is _WITH_INFO:
            self._follow(sub.callback(*taken))
        else:
            self._follow(sub.callback(taken[0]))

    def _run_guard(self, guard: Any) -> None:
        guard._executor_triggered = False
        self._follow(guard.callback())

    def _run_client(self, client: Any) -> None:
        header, response = client.handle.take_response(client.srv_type.Response)
        if header is None:
            return
        try:
            future = client.get_pending_request(header.request_id.sequence_number)
        except KeyError:  # the request was cancelled
            return
        future._set_executor(self)
        future.set_result(response)

    def _run_service(self, srv: Any) -> None:
        request, header = srv.handle.service_take_request(srv.srv_type.Request)
        if header is None:
            return
        response = srv.callback(request, srv.srv_type.Response())
        if type(response) is CoroutineType:
            self._follow(self._respond(srv, response, header))
        else:
            srv.send_response(response, header)

    @staticmethod
    async def _respond(srv: Any, pending: Any, header: Any) -> None:
        srv.send_response(await pending, header)

    def _run_waitable(self, waitable: Any) -> None:
        data = waitable.take_data()
        for future in waitable._futures:
            future._set_executor(self)
        self._follow(waitable.execute(data))

    def _follow(self, result: Any) -> None:
        """Drive a callback's coroutine; one that awaits goes on as an rclpy ``Task``."""
        if type(result) is not CoroutineType:
            return
        try:
            result.send(None)
        except StopIteration:
            return
        task = Task(result, executor=self)
        with self._tasks_lock:
            self._tasks.append((task, None, None))

    def _run_tasks(self) -> bool:
        """Resume the pending tasks once, as rclpy does before it waits; True if any ran."""
        with self._tasks_lock:
            tasks = [task for task, _, _ in self._tasks]
        ran = False
        try:
            for task in reversed(tasks):
                if not task.executing() and not task.done():
                    ran = True
                    task()
                    error = task.exception()
                    if error is not None:
                        raise error
        finally:
            with self._tasks_lock:
                self._tasks = [entry for entry in self._tasks
                               if not entry[0].done() and not entry[0].cancelled()]
        return ran


def _alive(entity: Any) -> bool:
    """Return False if ``entity`` was destroyed (its handle, or a waitable, refuses use)."""
    item = getattr(entity, 'handle', entity)
    try:
        item.__enter__()
    except InvalidHandle:
        return False
    item.__exit__(None, None, None)
    return True
