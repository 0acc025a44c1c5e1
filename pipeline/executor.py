"""Where independent work units run: inline, in a local process pool (the default), or on Ray.

Collect units and closed-loop flights are seeded by what they carry, so the results do not
depend on the worker, the node or the order: the same config gives the same datasets and
flights with `executor=local` and `executor=ray`, on one node or many.

Each worker builds its world once (`init(*init_args)`) and then runs many units, as the local
pool always did; on Ray the init arguments (config, trained weights) go to the object store
once and every worker fetches them once. Ray actors restart when their process dies
(`max_restarts=-1`) and the unit they were running is sent again (`max_task_retries=-1`), so a
lost worker or node costs time, not results. Ray is imported only when chosen (`pip install -e
'.[ray]'`); no scheduling of our own beyond handing units to idle workers in order.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import socket
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from multiprocessing.pool import IMapIterator
from typing import Any

from pipeline.choices import Executor
from pipeline.errors import ConfigError, WorkerLostError

Unit = Any
Located = tuple[str, Any]  # (node the unit ran on, its result)


def node_name() -> str:
    """The Ray node id (shortened) inside a Ray worker, else this machine's host name."""
    try:
        import ray
    except ImportError:
        return socket.gethostname()
    if ray.is_initialized():
        return ray.get_runtime_context().get_node_id()[:12]
    return socket.gethostname()


_INIT_FAILURE: list[Exception] = []  # a process-pool worker's failed init, raised by its units
PARENT_POLL_S = 0.2  # how often a local pool worker checks that its stage still runs
WORKER_CHECK_S = 0.5  # how often a stage checks that its local pool workers still run
TERMINATE_S = 10.0  # a local pool's terminate takes ~0.2 s; past this it is stuck (_Processes)


def _exit_with(parent_pid: int) -> None:
    """End this worker as soon as its stage's process is gone.

    A stage killed outright (SIGKILL, the OOM killer) cannot terminate its pool, and its
    workers went on with their units until a result had nowhere to go: a whole flight or
    shard of CPU taken from the rerun. A thread that polls the parent's pid works wherever
    Python does (Linux's PR_SET_PDEATHSIG would not on macOS); the worker's units write
    nothing, so ending it abruptly loses nothing.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-stage", daemon=True).start()


def _init_or_keep_failure(parent_pid: int, init: Callable[..., None], *init_args: Any) -> None:
    """A local pool worker's init. multiprocessing.Pool starts a new worker in place of one
    whose initializer raised, forever, so the stage would hang; the failure is kept instead
    and raised by the worker's first unit, which fails the stage with the original error."""
    _exit_with(parent_pid)
    try:
        init(*init_args)
    except Exception as error:
        _INIT_FAILURE.append(error)


def _located(fn: Callable[[Unit], Any], unit: Unit) -> Located:
    if _INIT_FAILURE:
        raise _INIT_FAILURE[0]
    return node_name(), fn(unit)


class _Inline:
    """No worker: the units run here, one after another (workers == 1)."""

    def imap(self, fn: Callable[[Unit], Any], units: Iterable[Unit]) -> Iterator[Located]:
        return (_located(fn, unit) for unit in units)


class _Processes:
    """The local default: `workers` spawned processes, each with its own world.

    multiprocessing.Pool has two hangs that a stage must not inherit. A worker that dies under a
    unit (SIGKILL, the OOM killer) is replaced, but its unit is never sent again, so `imap`
    waited for ever: the workers are watched instead, and a death fails the stage with a
    one-line error. And `terminate` can wait for ever on a queue's write lock held by a worker it
    has just killed mid-write (CPython #96995; 10 in 300 tries when a failed init raises from
    both workers at once, docs/analysis/pool_terminate.py, and once in CI): it is given
    TERMINATE_S, and after that the workers are killed and its threads (daemons) are left to
    the process's exit.
    """

    def __init__(self, workers: int, init: Callable[..., None], init_args: tuple) -> None:
        before = set(multiprocessing.active_children())
        self.pool = multiprocessing.get_context("spawn").Pool(
            workers, _init_or_keep_failure, (os.getpid(), init, *init_args)
        )
        # Pool starts its workers before it returns; public API rather than Pool._pool
        self.workers = [p for p in multiprocessing.active_children() if p not in before]

    def imap(self, fn: Callable[[Unit], Any], units: Iterable[Unit]) -> Iterator[Located]:
        return self._watched(self.pool.imap(functools.partial(_located, fn), units))

    def _watched(self, results: IMapIterator) -> Iterator[Located]:
        while True:
            try:
                located = results.next(timeout=WORKER_CHECK_S)
            except StopIteration:
                return
            except multiprocessing.TimeoutError:
                self._stop_if_a_worker_died()
                continue
            yield located

    def _stop_if_a_worker_died(self) -> None:
        for worker in self.workers:
            if worker.exitcode is not None:
                raise WorkerLostError(
                    f"a worker process (pid {worker.pid}) ended with exit code "
                    f"{worker.exitcode} while the stage ran (a negative code is the signal that "
                    "ended it, -9 for the OOM killer; an error of its own is printed above): a "
                    "unit it held is lost, so the stage stops: run the same command again to "
                    "resume or redo it"
                )

    def close(self) -> None:
        ending = threading.Thread(target=self._terminate, name="pool-terminate", daemon=True)
        ending.start()
        ending.join(TERMINATE_S)
        if ending.is_alive():
            for worker in self.workers:
                worker.kill()
                worker.join()

    def _terminate(self) -> None:
        self.pool.terminate()
        self.pool.join()


class _RayWorker:
    """One Ray actor: a world built once, then units in turn."""

    def __init__(self, init: Callable[..., None], init_args: tuple) -> None:
        import torch

        torch.set_num_threads(1)
        init(*init_args)

    def run(self, fn: Callable[[Unit], Any], indexed: tuple[int, Unit]) -> tuple[int, Located]:
        index, unit = indexed
        return index, _located(fn, unit)


class _Ray:
    """`workers` Ray actors of one CPU each, fed by Ray's ActorPool."""

    def __init__(
        self, address: str, workers: int, init: Callable[..., None], init_args: tuple
    ) -> None:
        try:
            import ray
            from ray.util import ActorPool
        except ImportError:
            raise ConfigError(
                "executor=ray needs Ray: pip install -e '.[ray]' (or executor=local)"
            ) from None
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address:  # join a cluster: "auto" or "ray://host:port"
                ray.init(address=address, **options)
            else:  # a local instance of `workers` CPUs
                # Ray's own servers listen on every interface (2.60 ignores a node IP of
                # 127.0.0.1); its token authentication, on by default, guards them.
                ray.init(num_cpus=workers, **options)
        # One CPU per worker: more workers than the cluster's CPUs would wait forever.
        workers = max(1, min(workers, int(ray.cluster_resources().get("CPU", 1))))
        actor = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=-1)(_RayWorker)
        # Once, not once per worker or per unit; held here so that a restarted worker can
        # fetch it again (Ray frees an object nobody references).
        self.shared = ray.put(init_args)
        self.actors: list[Any] = [actor.remote(init, self.shared) for _ in range(workers)]
        self.pool = ActorPool(self.actors)

    def imap(self, fn: Callable[[Unit], Any], units: Iterable[Unit]) -> Iterator[Located]:
        """Results in the order of `units`; each worker takes the next unit as soon as it is free.

        ActorPool.map keeps a finished worker idle until every result before its own has been
        consumed (a long flight holds the other worker back), so the pool is drained unordered
        and the results are put back in order here.
        """
        done: dict[int, Located] = {}
        next_index = 0
        for index, located in self.pool.map_unordered(
            lambda worker, indexed: worker.run.remote(fn, indexed), list(enumerate(units))
        ):
            done[index] = located
            while next_index in done:
                yield done.pop(next_index)
                next_index += 1

    def close(self) -> None:
        for worker in self.actors:
            self.ray.kill(worker, no_restart=True)
        if self.started:
            self.ray.shutdown()


@contextmanager
def worker_pool(
    settings: Mapping[str, Any],
    workers: int,
    init: Callable[..., None],
    init_args: tuple,
    close: Callable[[], None] | None = None,
) -> Iterator[_Inline | _Processes | _Ray]:
    """A pool whose `imap(fn, units)` yields (node, fn(unit)) in the order of `units`.

    `settings` is the config's root (plain or DictConfig): `executor` and `ray.address`.
    `close` releases what `init` built (worlds, pybullet clients); a worker process releases
    it when it exits, the inline pool calls it here when the pool ends, so a stage that runs
    inline leaves no world behind in its process.
    """
    executor = Executor(settings["executor"])
    pool: _Inline | _Processes | _Ray
    if executor == Executor.ray:
        pool = _Ray(str(settings["ray"]["address"] or ""), workers, init, init_args)
    elif workers > 1:
        pool = _Processes(workers, init, init_args)
    else:
        init(*init_args)  # one world in this process for every unit
        pool = _Inline()
    try:
        yield pool
    finally:
        if not isinstance(pool, _Inline):
            pool.close()
        elif close is not None:
            close()
