"""Running many independent tasks: in this process, in local processes, or on a Ray cluster.

One interface for every campaign (``rta eval run``, ``rta sim grid``, ``rta sim collect``,
``rta replay --jobs``): :meth:`Executor.run` maps a picklable module-level function over a
sequence of small task objects (a config name, a seed, a file reference: what a task needs,
not the models) and yields one :class:`TaskResult` per task **in task order**, whichever
worker finished first, so that a results file is the same for every executor and worker
count. ``setup`` runs once per worker before its first task (load models there, into module
state). A task that raises, or whose worker is lost (a killed process, a lost Ray node), is
retried up to ``max_attempts`` times in all and then reported as a failed result with the
error: never silently dropped. Progress shows as a tqdm bar on stderr when tqdm is installed.

- :class:`InlineExecutor`: in this process, one task at a time (debugging, tests);
- :class:`LocalExecutor`: a pool of local processes (the default);
- :class:`RayExecutor`: Ray actors, one per worker, on a local or an existing cluster
  (extra ``ray``); ``address=None`` starts a private local cluster.
"""

from __future__ import annotations

import logging
import os
import sys
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Generic, TypeVar, cast

from .._config import did_you_mean
from .._errors import ConfigError, require_extra
from .._tasks import Executor, TaskResult

__all__ = ["Executor", "InlineExecutor", "LocalExecutor", "RayExecutor", "TaskResult",
           "add_executor_arguments", "executor_from_args", "make_executor"]

T = TypeVar("T")
R = TypeVar("R")
log = logging.getLogger(__name__)

KINDS = ("local", "ray", "inline")
RAY_DEPTH = 2  # chunks queued at a Ray actor at once (one running, one waiting)
RAY_CHUNK_MAX = 16  # tasks per Ray call at most
RAY_LOST_WAIT_S = 10.0  # how long a dead actor's pending results may take to resolve
RAY_STALL_S = 900.0  # no result from any actor for this long: the cluster is stalled
RAY_STALL_RECOVERIES = 1  # fresh actors tried after a stall before the rest is given up
# how long fresh actors may take to start (process, imports, ``setup``) before the stall
# clock runs: on a loaded machine a start-up can take longer than a short stall timeout,
# and a slow start is not a stuck task
RAY_START_S = 600.0


class _Progress:
    def __init__(self, total: int, desc: str | None) -> None:
        self._bar: Any = None
        if desc is not None:
            try:
                from tqdm import tqdm
            except ImportError:  # pragma: no cover - tqdm comes with every campaign extra
                return
            self._bar = tqdm(total=total, desc=desc, file=sys.stderr)

    def tick(self) -> None:
        if self._bar is not None:
            self._bar.update(1)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _error_text(exc: BaseException) -> str:
    return "".join(traceback.format_exception_only(type(exc), exc)).strip()[:2000]


class _Run(Generic[T, R]):
    """The bookkeeping of one run: attempts, errors, progress, results held back until every
    earlier task is done (so that results come in task order)."""

    def __init__(self, tasks: Sequence[T], max_attempts: int, progress: str | None) -> None:
        self.tasks = tasks
        self.max_attempts = max_attempts
        self.attempts = [0] * len(tasks)
        self.bar = _Progress(len(tasks), progress)
        self._held: dict[int, TaskResult[T, R]] = {}
        self._next = 0

    def _release(self, r: TaskResult[T, R]) -> Iterator[TaskResult[T, R]]:
        self.bar.tick()
        self._held[r.index] = r
        while self._next in self._held:
            yield self._held.pop(self._next)
            self._next += 1

    def ok(self, i: int, value: R) -> Iterator[TaskResult[T, R]]:
        return self._release(TaskResult(i, self.tasks[i], value, None, self.attempts[i]))

    def abandon(self, i: int, error: str) -> Iterator[TaskResult[T, R]]:
        """Report task ``i`` as failed now, whatever its attempts."""
        return self._release(TaskResult(i, self.tasks[i], None, error, self.attempts[i]))

    def failed(self, i: int, error: str, again: deque[int]) -> Iterator[TaskResult[T, R]]:
        """Queue task ``i`` again, or report it once it has had every attempt."""
        if self.attempts[i] < self.max_attempts:
            again.append(i)
            return iter(())
        return self._release(TaskResult(i, self.tasks[i], None, error, self.attempts[i]))


class InlineExecutor:
    """Every task in this process, in order."""

    name = "inline"

    def __init__(self, max_attempts: int = 3) -> None:
        self.workers = 1
        self.max_attempts = _attempts(max_attempts)

    def run(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        setup: Callable[[], None] | None = None,
        progress: str | None = None,
    ) -> Iterator[TaskResult[T, R]]:
        st: _Run[T, R] = _Run(tasks, self.max_attempts, progress)
        todo = deque(range(len(tasks)))
        try:
            if setup is not None:
                setup()
            while todo:
                i = todo.popleft()
                st.attempts[i] += 1
                try:
                    value = fn(tasks[i])
                except Exception as exc:
                    # retried at once: the order of results stays the order of tasks
                    again: deque[int] = deque()
                    yield from st.failed(i, _error_text(exc), again)
                    todo.extendleft(again)
                    continue
                yield from st.ok(i, value)
        finally:
            st.bar.close()


class LocalExecutor:
    """A pool of ``workers`` local processes.

    A task that raises is retried. A worker that dies takes its pool down with every task in
    flight: those tasks are not charged an attempt but run again one at a time, alone in a
    pool of one, so that only the task that kills its worker uses up its attempts.
    """

    name = "local"

    def __init__(self, workers: int, max_attempts: int = 3) -> None:
        if workers < 1:
            raise ConfigError(f"workers: must be >= 1, got {workers}")
        self.workers = workers
        self.max_attempts = _attempts(max_attempts)

    def run(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        setup: Callable[[], None] | None = None,
        progress: str | None = None,
    ) -> Iterator[TaskResult[T, R]]:
        st: _Run[T, R] = _Run(tasks, self.max_attempts, progress)
        todo = deque(range(len(tasks)))
        solo: deque[int] = deque()  # in flight when a pool broke: rerun alone
        try:
            while todo or solo:
                if solo:
                    yield from self._round(fn, setup, deque([solo.popleft()]), 1, st, solo)
                else:
                    yield from self._round(fn, setup, todo, self.workers, st, solo)
        finally:
            st.bar.close()

    def _round(
        self,
        fn: Callable[[T], R],
        setup: Callable[[], None] | None,
        queue: deque[int],
        width: int,
        st: _Run[T, R],
        solo: deque[int],
    ) -> Iterator[TaskResult[T, R]]:
        """One process pool, until ``queue`` is done or the pool breaks."""
        pool = ProcessPoolExecutor(width, initializer=setup)
        running: dict[Future[R], int] = {}
        try:
            while queue or running:
                while queue and len(running) < width:
                    i = queue.popleft()
                    st.attempts[i] += 1
                    running[pool.submit(fn, st.tasks[i])] = i
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    i = running.pop(fut)
                    exc = fut.exception()
                    if exc is None:
                        yield from st.ok(i, fut.result())
                    elif isinstance(exc, BrokenProcessPool):
                        if width == 1:  # alone in its pool: this task killed its worker
                            yield from st.failed(i, f"worker lost: {_error_text(exc)}", solo)
                        else:
                            for j in (i, *running.values()):
                                st.attempts[j] -= 1
                                solo.append(j)
                            running.clear()
                        return
                    else:
                        yield from st.failed(i, _error_text(exc), queue)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Ray actors, one per worker, each running ``setup`` once.

    ``address``: ``None`` starts a private local cluster (``num_cpus = workers``) that
    :meth:`close` shuts down; ``"auto"`` or ``"ray://host:10001"`` joins an existing one (left
    running). Tasks and results travel through Ray's object store: keep them small. A lost
    actor is replaced and its task retried.

    ``stall_timeout_s``: when no actor returns anything for this long (a stuck cluster: a
    CI run once saw Ray's driver wait for an actor registration that never completed, on a
    starved machine), the actors are replaced and their unfinished tasks sent again
    (uncharged, :data:`RAY_STALL_RECOVERIES` times); after that every task not finished is
    reported failed (``ray: stalled ...``) instead of the run hanging. It must exceed the
    longest chunk's run time (up to :data:`RAY_CHUNK_MAX` tasks); ``None`` waits forever.
    """

    name = "ray"

    def __init__(
        self,
        workers: int | None = None,
        address: str | None = None,
        max_attempts: int = 3,
        stall_timeout_s: float | None = RAY_STALL_S,
    ) -> None:
        if workers is not None and workers < 1:
            raise ConfigError(f"workers: must be >= 1, got {workers}")
        if stall_timeout_s is not None and (
            isinstance(stall_timeout_s, bool)
            or not isinstance(stall_timeout_s, (int, float))
            or not stall_timeout_s > 0
        ):
            raise ConfigError(f"stall_timeout_s: must be > 0 or None, got {stall_timeout_s!r}")
        self.stall_timeout_s = stall_timeout_s
        self.address = address = ray_address(address)
        self.max_attempts = _attempts(max_attempts)
        self._ray: Any = cast(Any, require_extra("ray", "ray"))
        self._started = False
        self._worker_cls: Any = None
        if not self._ray.is_initialized():
            kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "configure_logging": False,
            }
            if address:
                kwargs["address"] = address
            else:
                kwargs["num_cpus"] = workers or 1
            self._ray.init(**kwargs)
            self._started = not address
        cpus = int(self._ray.cluster_resources().get("CPU", 1))
        self.workers = workers or max(cpus, 1)

    def close(self) -> None:
        """Shut down the private cluster this executor started (not a joined one)."""
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
        self._started = False

    def run(
        self,
        fn: Callable[[T], R],
        tasks: Sequence[T],
        *,
        setup: Callable[[], None] | None = None,
        progress: str | None = None,
    ) -> Iterator[TaskResult[T, R]]:
        ray = self._ray
        if self._worker_cls is None:
            # one remote class per executor: exporting it again for every run, right after
            # the previous run's actors were killed, once hung in Ray's GCS key-value put
            # (CI, Ray's test of a lost actor; ray-project/ray#17369 is a similar race)
            self._worker_cls = ray.remote(num_cpus=1, max_restarts=0)(_RayWorker)
        worker_cls = self._worker_cls

        def spawn() -> Any:
            return worker_cls.remote(setup)

        st: _Run[T, R] = _Run(tasks, self.max_attempts, progress)
        todo = deque(range(len(tasks)))
        solo: set[int] = set()  # tasks that were on a lost actor: sent alone from now on
        n_actors = max(1, min(self.workers, len(tasks)))
        size = chunk_size(len(tasks), n_actors)
        # each actor holds up to RAY_DEPTH chunks: the next one waits at the actor while the
        # current one runs, so the driver's round trip is not idle time on the worker
        queues: dict[int, tuple[Any, deque[tuple[Any, list[int]]]]] = {}
        for _ in range(n_actors):
            a = spawn()
            queues[id(a)] = (a, deque())
        self._await_start(queues)
        owner: dict[Any, int] = {}  # pending ref -> its actor's key
        stalls = 0
        try:
            while todo or owner:
                for key, (actor, q) in list(queues.items()):
                    while todo and len(q) < RAY_DEPTH:
                        if q and (todo[0] in solo or any(c[0] in solo for _, c in q)):
                            break  # a suspect runs alone on its actor: its death is its own
                        chunk = _next_chunk(todo, solo, size)
                        for i in chunk:
                            st.attempts[i] += 1
                        ref = actor.run.remote(fn, [tasks[i] for i in chunk])
                        q.append((ref, chunk))
                        owner[ref] = key
                ready, _ = ray.wait(list(owner), num_returns=1, timeout=self.stall_timeout_s)
                if not ready:
                    stalls += 1
                    yield from self._stalled(st, queues, owner, todo, solo,
                                             stalls > RAY_STALL_RECOVERIES, spawn)
                    continue
                (ref,) = ready
                stalls = 0  # progress: a later stall gets its own recovery
                key = owner.pop(ref)
                actor, q = queues[key]
                chunk = next(c for r, c in q if r == ref)
                try:
                    outcomes = ray.get(ref)
                except ray.exceptions.RayActorError as exc:
                    yield from self._lost(st, queues, owner, key, exc, todo, solo, spawn)
                    continue
                except ray.exceptions.RayTaskError as exc:  # the chunk runner itself failed
                    q.remove((ref, chunk))
                    for i in chunk:
                        yield from st.failed(i, _error_text(exc.cause or exc), todo)
                    continue
                q.remove((ref, chunk))
                yield from _outcomes(st, chunk, outcomes, todo)
        finally:
            st.bar.close()
            self._kill(queues)

    def _kill(self, queues: dict[int, tuple[Any, deque[tuple[Any, list[int]]]]]) -> None:
        """Kill every actor of ``queues`` (one already gone is skipped)."""
        for actor, _ in queues.values():
            try:
                self._ray.kill(actor)
            except Exception:  # already gone
                continue

    def _stalled(
        self,
        st: _Run[T, R],
        queues: dict[int, tuple[Any, deque[tuple[Any, list[int]]]]],
        owner: dict[Any, int],
        todo: deque[int],
        solo: set[int],
        give_up: bool,
        spawn: Callable[[], Any],
    ) -> Iterator[TaskResult[T, R]]:
        """Nothing came back within ``stall_timeout_s``: replace every actor and send its
        unfinished tasks again uncharged, each alone (one of them may be what stalls), or
        (``give_up``) report every task not finished as failed, so that the run ends with
        what it has."""
        unfinished = [i for _, q in queues.values() for _, chunk in q for i in chunk]
        log.warning("ray: no result within %g s from %d actors (%d tasks unfinished)%s",
                    self.stall_timeout_s, len(queues), len(unfinished) + len(todo),
                    ": giving up" if give_up else ": replacing the actors")
        self._kill(queues)
        n = len(queues)
        queues.clear()
        owner.clear()
        if give_up:
            why = (f"ray: stalled: no result from any actor within {self.stall_timeout_s:g} s, "
                   f"{RAY_STALL_RECOVERIES + 1} times; the task was not finished")
            for i in sorted({*unfinished, *todo}):
                yield from st.abandon(i, why)
            todo.clear()
            return
        for i in unfinished:
            st.attempts[i] -= 1
            solo.add(i)
        todo.extendleft(sorted(unfinished, reverse=True))
        for _ in range(n):
            a = spawn()
            queues[id(a)] = (a, deque())
        self._await_start(queues)

    def _await_start(self, queues: dict[int, tuple[Any, deque[tuple[Any, list[int]]]]]) -> None:
        """Wait (up to ``RAY_START_S``) until every actor of ``queues`` has started, so that
        the stall clock measures work, not start-up. An actor that fails to start is left
        to the usual paths (its tasks come back as a lost actor, or as a stall)."""
        if self.stall_timeout_s is None:
            return
        refs = [actor.ready.remote() for actor, _ in queues.values()]
        ready, _ = self._ray.wait(refs, num_returns=len(refs), timeout=RAY_START_S)
        if len(ready) < len(refs):
            log.warning("ray: %d of %d actors not started within %g s",
                        len(refs) - len(ready), len(refs), RAY_START_S)

    def _lost(
        self,
        st: _Run[T, R],
        queues: dict[int, tuple[Any, deque[tuple[Any, list[int]]]]],
        owner: dict[Any, int],
        key: int,
        exc: BaseException,
        todo: deque[int],
        solo: set[int],
        spawn: Callable[[], Any],
    ) -> Iterator[TaskResult[T, R]]:
        """An actor died: chunks it finished still count. Which of its unfinished tasks killed
        it is unknown (even a finished task's reply can die with it), so they go back
        uncharged as suspects, each to run alone on an actor; a suspect that dies alone is
        charged the attempt. A new actor replaces the dead one."""
        ray = self._ray
        _, q = queues.pop(key)
        unfinished: list[list[int]] = []
        for ref, chunk in q:
            owner.pop(ref, None)
            outcomes: Any = None
            try:
                # every ref of a dead actor resolves soon, to its result (it finished before
                # the death: its result may still be on its way) or to the death's error
                if ray.wait([ref], timeout=RAY_LOST_WAIT_S)[0]:
                    outcomes = ray.get(ref)
            except Exception:  # the actor's death, or a reply lost with it: not finished
                outcomes = None
            if outcomes is not None:
                yield from _outcomes(st, chunk, outcomes, todo)
            else:
                unfinished.append(chunk)
        requeue: list[int] = []
        if len(unfinished) == 1 and len(unfinished[0]) == 1 and unfinished[0][0] in solo:
            # a suspect alone on its actor: the death is its own
            yield from st.failed(unfinished[0][0], f"worker lost: {_error_text(exc)}", todo)
        else:
            for chunk in unfinished:
                for i in chunk:
                    st.attempts[i] -= 1
                    solo.add(i)
                    requeue.append(i)
        todo.extendleft(reversed(requeue))
        a = spawn()
        queues[id(a)] = (a, deque())


def chunk_size(n_tasks: int, workers: int) -> int:
    """Tasks per Ray call: about eight chunks per worker (load balance), at most 16 tasks (a
    lost actor costs at most that much work), at least one."""
    return max(1, min(RAY_CHUNK_MAX, -(-n_tasks // (8 * max(1, workers)))))


def _next_chunk(todo: deque[int], solo: set[int], size: int) -> list[int]:
    first = todo.popleft()
    chunk = [first]
    if first in solo:
        return chunk
    while todo and len(chunk) < size and todo[0] not in solo:
        chunk.append(todo.popleft())
    return chunk


def _outcomes(
    st: _Run[T, R], chunk: list[int], outcomes: Any, todo: deque[int]
) -> Iterator[TaskResult[T, R]]:
    for i, (ok, value) in zip(chunk, outcomes):
        if ok:
            yield from st.ok(i, cast(R, value))
        else:
            yield from st.failed(i, str(value), todo)


def ray_address(address: str | None) -> str | None:
    """The cluster to join: ``address``, else ``$RAY_ADDRESS`` (set by ``ray job submit`` and
    by ``ray start``'s instructions), else ``None`` (a private local cluster)."""
    return address or os.environ.get("RAY_ADDRESS") or None


class _RayWorker:
    """A Ray actor: ``setup`` once (models into module state), then tasks."""

    def __init__(self, setup: Callable[[], None] | None) -> None:
        if setup is not None:
            setup()

    def ready(self) -> bool:
        """True once ``setup`` has run (a call queued behind the constructor)."""
        return True

    def run(self, fn: Callable[[Any], Any], chunk: list[Any]) -> list[tuple[bool, Any]]:
        """Each task's (True, value) or (False, error text): one task's error stays its own."""
        out: list[tuple[bool, Any]] = []
        for task in chunk:
            try:
                out.append((True, fn(task)))
            except Exception as exc:
                out.append((False, _error_text(exc)))
        return out


def _attempts(n: int) -> int:
    if n < 1:
        raise ConfigError(f"max_attempts: must be >= 1, got {n}")
    return n


def make_executor(
    kind: str = "local", workers: int = 1, address: str | None = None, max_attempts: int = 3
) -> InlineExecutor | LocalExecutor | RayExecutor:
    """An executor by name (``--executor local|ray|inline``)."""
    if kind == "inline" or (kind == "local" and workers == 1):
        return InlineExecutor(max_attempts)
    if kind == "local":
        return LocalExecutor(workers, max_attempts)
    if kind == "ray":
        return RayExecutor(workers, address, max_attempts)
    raise ConfigError(f"executor: {kind!r} is not allowed; allowed values: {list(KINDS)}"
                      f"{did_you_mean(kind, list(KINDS))}")


def add_executor_arguments(
    parser: Any, default_workers: int, workers_flags: Sequence[str] = ("--workers",)
) -> None:
    """``--executor``, ``--workers``, ``--address`` and ``--retries`` for a campaign command."""
    parser.add_argument(
        "--executor",
        default=os.environ.get("RTA_EXECUTOR", "local"),
        choices=KINDS,
        help="where tasks run (ray: extra 'ray'); default $RTA_EXECUTOR, else local",
    )
    parser.add_argument(
        *workers_flags,
        dest="workers",
        type=int,
        default=default_workers,
        help="worker processes or Ray actors",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="ray: an existing cluster ('auto', 'ray://host:10001'); default $RAY_ADDRESS, "
        "else a private local one",
    )
    parser.add_argument(
        "--retries", type=int, default=2, help="times a failed or lost task is tried again"
    )


def executor_from_args(args: Any) -> InlineExecutor | LocalExecutor | RayExecutor:
    return make_executor(args.executor, args.workers, args.address, args.retries + 1)


__all__ = [
    "Executor",
    "InlineExecutor",
    "LocalExecutor",
    "RayExecutor",
    "TaskResult",
    "add_executor_arguments",
    "chunk_size",
    "executor_from_args",
    "make_executor",
    "ray_address",
]
