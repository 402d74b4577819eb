"""The campaign executors: task order, per-worker setup, retries, lost workers, Ray."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from rta_sdk.errors import ConfigError
from rta_sdk.executor import (
    InlineExecutor,
    LocalExecutor,
    TaskResult,
    make_executor,
)

_SETUPS: list[int] = []


def setup() -> None:
    _SETUPS.append(os.getpid())


def square(task: tuple[int, str]) -> tuple[int, int, int]:
    """(n, n*n, setups seen by this worker); ``kind`` says how to misbehave."""
    n, kind = task
    if kind == "raise":
        raise ValueError(f"task {n} is bad")
    if kind == "die":
        os._exit(3)  # the worker process dies
    if kind.startswith("flaky:"):
        marker = Path(kind[len("flaky:") :])
        if not marker.exists():
            marker.write_text("tried once")
            raise RuntimeError("transient")
    return n, n * n, _SETUPS.count(os.getpid())


def values(results: list[TaskResult]) -> list[object]:
    return [r.value[:2] if r.ok else r.error for r in results]


@pytest.mark.parametrize(
    "make", [lambda: InlineExecutor(), lambda: LocalExecutor(2)], ids=["inline", "local"]
)
def test_results_come_in_task_order_with_setup_once_per_worker(make) -> None:
    _SETUPS.clear()
    ex = make()
    tasks = [(n, "ok") for n in range(40)]
    res = list(ex.run(square, tasks, setup=setup, progress=None))
    assert [r.index for r in res] == list(range(40))
    assert [r.value[:2] for r in res] == [(n, n * n) for n in range(40)]
    assert all(r.ok and r.attempts == 1 and r.task == tasks[r.index] for r in res)
    assert {r.value[2] for r in res} == {1}  # each worker ran setup exactly once


def test_a_raising_task_is_retried_then_reported_never_dropped(tmp_path: Path) -> None:
    for ex in (InlineExecutor(max_attempts=3), LocalExecutor(2, max_attempts=3)):
        flaky = tmp_path / f"flaky-{ex.name}"
        tasks = [(0, "ok"), (1, "raise"), (2, f"flaky:{flaky}"), (3, "ok")]
        res = list(ex.run(square, tasks))
        assert [r.index for r in res] == [0, 1, 2, 3]
        assert (
            not res[1].ok and res[1].attempts == 3 and "ValueError: task 1 is bad" in res[1].error
        )
        assert res[2].ok and res[2].attempts == 2 and res[2].value[:2] == (2, 4)
        assert res[0].attempts == res[3].attempts == 1


def test_a_task_that_kills_its_worker_fails_alone_and_the_others_complete() -> None:
    ex = LocalExecutor(2, max_attempts=2)
    tasks = [(n, "die" if n == 3 else "ok") for n in range(8)]
    res = list(ex.run(square, tasks))
    assert [r.index for r in res] == list(range(8))
    assert not res[3].ok and "worker lost" in (res[3].error or "") and res[3].attempts == 2
    assert all(r.ok and r.attempts == 1 for r in res if r.index != 3)
    assert values(res)[:3] == [(0, 0), (1, 1), (2, 4)]


def test_make_executor_and_bad_arguments() -> None:
    assert isinstance(make_executor("local", 1), InlineExecutor)  # one worker: no processes
    assert isinstance(make_executor("local", 2), LocalExecutor)
    assert isinstance(make_executor("inline", 4), InlineExecutor)
    with pytest.raises(ConfigError, match=r"executor: 'dask' is not allowed; allowed values"):
        make_executor("dask", 2)
    with pytest.raises(ConfigError, match="workers: must be >= 1"):
        LocalExecutor(0)
    with pytest.raises(ConfigError, match="max_attempts: must be >= 1"):
        InlineExecutor(0)


def test_missing_ray_extra_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    from rta_sdk.errors import MissingExtraError

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(MissingExtraError, match=r"pip install 'rta-sdk\[ray\]'"):
        make_executor("ray", 2)


@pytest.mark.slow
def test_ray_gives_the_same_results_and_survives_a_lost_actor() -> None:
    ray = pytest.importorskip("ray")
    import ray.cloudpickle as rcp

    from rta_sdk.executor import RayExecutor

    rcp.register_pickle_by_value(sys.modules[__name__])  # the tests are not on workers' path
    ex = RayExecutor(workers=2)
    try:
        tasks = [(n, "raise" if n == 5 else ("die" if n == 7 else "ok")) for n in range(12)]
        res = list(ex.run(square, tasks, setup=setup))
        local = list(LocalExecutor(2).run(square, tasks, setup=setup))
        assert [r.index for r in res] == list(range(12))
        ok = [i for i in range(12) if i not in (5, 7)]
        assert [res[i].value[:2] for i in ok] == [local[i].value[:2] for i in ok]
        assert "ValueError: task 5 is bad" in (res[5].error or "") and res[5].attempts == 3
        assert "worker lost" in (res[7].error or "") and res[7].attempts == 3
        assert ray.is_initialized()
    finally:
        ex.close()
    assert not ray.is_initialized()
