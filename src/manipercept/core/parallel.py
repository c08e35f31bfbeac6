"""Where the tasks of a long command run: in this process, in local worker processes
(``--jobs``) or on a Ray cluster (``--ray``), behind one interface, :func:`open_pool`.

Ray is the optional extra ``manipercept[ray]``; it is imported only when a pool on Ray opens.
A task is a module-level function and its arguments (pickled to the workers); its result comes
back to this process, which alone writes the command's files.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol

from manipercept.errors import InputError

# A task whose worker process dies (killed, out of memory, its node lost) runs again at most
# this often; an exception raised by the task itself is never retried (it would raise again).
MAX_RETRIES = 2
# Tasks in flight per worker: enough that none waits for the next, few enough that a
# million-task command holds only a window of them (their inputs and results) at a time.
TASKS_PER_WORKER = 2


@dataclass(frozen=True)
class Workers:
    """Where tasks run.

    Attributes:
        jobs: worker processes on this machine (1: in this process). With ``ray`` = "" the CPUs
            of the local Ray cluster started for the command (0: all cores); unused with an address.
        ray: None: no Ray; "": a local Ray cluster started for the command (or the one this
            process is already connected to); else the address of a running cluster ("auto",
            "HOST:6379", "ray://HOST:10001").
    """

    jobs: int = 1
    ray: str | None = None

    @property
    def in_process(self) -> bool:
        """Tasks run here, one after another (their logs go where this process's go)."""
        return self.ray is None and self.jobs <= 1


class Pool(Protocol):
    """Runs tasks; ``imap_unordered`` yields ``(index, result)`` of each call as it finishes (in
    order in this process). Closing the iterator early (an exception, an interrupt) cancels the
    calls still running. A task's exception is raised here, as it was raised there."""

    workers: int

    def imap_unordered(self, fn: Callable[..., Any], calls: Iterable[tuple]) -> Iterator[tuple[int, Any]]: ...


def ordered(results: Iterator[tuple[int, Any]]) -> Iterator[Any]:
    """The results of ``Pool.imap_unordered`` in call order (those that finish early wait here)."""
    waiting: dict[int, Any] = {}
    following = 0
    for index, result in results:
        waiting[index] = result
        while following in waiting:
            yield waiting.pop(following)
            following += 1


@contextmanager
def open_pool(workers: Workers) -> Iterator[Pool]:
    """The pool of ``workers``; a local Ray cluster started here is shut down on leaving.

    Open it before setting signal handlers: ``ray.init`` sets its own for SIGTERM.

    Raises:
        InputError: (source ``--ray``) Ray is not installed, or the cluster cannot be reached.
    """
    if workers.ray is not None:
        with _ray_pool(workers) as pool:
            yield pool
    elif workers.jobs <= 1:
        yield _InProcess()
    else:
        with _processes(workers.jobs) as pool:
            yield pool


class _InProcess:
    workers = 1

    def imap_unordered(self, fn: Callable[..., Any], calls: Iterable[tuple]) -> Iterator[tuple[int, Any]]:
        for index, args in enumerate(calls):
            yield index, fn(*args)


def _windowed(calls: Iterable[tuple], window: int, submit: Callable[[tuple], Any],
              wait_one: Callable[[list], list], result: Callable[[Any], Any]) -> Iterator[tuple[int, Any]]:
    """At most ``window`` calls in flight; yields ``(index, result)`` as each finishes."""
    pending: dict[Any, int] = {}
    remaining = iter(enumerate(calls))
    while True:
        for index, args in remaining:
            pending[submit(args)] = index
            if len(pending) >= window:
                break
        if not pending:
            return
        for handle in wait_one(list(pending)):
            yield pending.pop(handle), result(handle)


@dataclass
class _ProcessPool:
    executor: Any
    workers: int

    def imap_unordered(self, fn: Callable[..., Any], calls: Iterable[tuple]) -> Iterator[tuple[int, Any]]:
        from concurrent.futures import FIRST_COMPLETED, wait

        try:
            yield from _windowed(calls, TASKS_PER_WORKER * self.workers, lambda args: self.executor.submit(fn, *args),
                                 lambda futures: list(wait(futures, return_when=FIRST_COMPLETED).done),
                                 lambda future: future.result())
        except BaseException:  # an interrupt reaches only this process: stop the workers at once
            import multiprocessing

            self.executor.shutdown(wait=False, cancel_futures=True)
            for child in multiprocessing.active_children():
                child.terminate()
            raise


@contextmanager
def _processes(jobs: int) -> Iterator[_ProcessPool]:
    """``jobs`` worker processes, started by ``spawn`` (PyBullet and the thread pools start clean)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as executor:
        yield _ProcessPool(executor, jobs)


@dataclass
class _RayPool:
    ray: Any
    workers: int

    def imap_unordered(self, fn: Callable[..., Any], calls: Iterable[tuple]) -> Iterator[tuple[int, Any]]:
        ray = self.ray
        remote = ray.remote(max_retries=MAX_RETRIES, retry_exceptions=False)(fn)
        running: set[Any] = set()

        def submit(args: tuple) -> Any:
            ref = remote.remote(*args)
            running.add(ref)
            return ref

        def result(ref: Any) -> Any:
            running.discard(ref)  # a result held by no reference leaves the object store
            try:
                return ray.get(ref)
            except ray.exceptions.RayTaskError as error:
                raise error.cause from None  # the task's own exception (an InputError stays one line)

        try:
            yield from _windowed(calls, TASKS_PER_WORKER * self.workers, submit,
                                 lambda refs: ray.wait(refs, num_returns=1)[0], result)
        finally:
            for ref in running:
                ray.cancel(ref, force=True)


def require_ray() -> Any:
    """The ``ray`` module.

    Raises:
        InputError: (source ``--ray``) Ray is not installed.
    """
    try:
        import ray
    except ImportError:
        raise InputError("--ray", "Ray is not installed; install it with `pip install manipercept[ray]`") from None
    return ray


def check_ray_address(address: str) -> None:
    """Refuses a ``HOST:PORT`` address where nothing listens (Ray itself would retry for
    minutes); "auto" and ``ray://`` addresses are left to Ray.

    Raises:
        InputError: (source ``--ray``) the address is not HOST:PORT or nothing answers there.
    """
    if address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise InputError("--ray", f"expected auto, HOST:PORT or ray://HOST:PORT, got {address!r}")
    import socket

    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as error:
        raise InputError("--ray", f"no Ray cluster answers at {address} ({error.strerror or error})") from None


@contextmanager
def _ray_pool(workers: Workers) -> Iterator[_RayPool]:
    """The Ray cluster at ``workers.ray``, or a local one of ``workers.jobs`` CPUs (all: 0)."""
    ray = require_ray()
    started = not ray.is_initialized()
    if started:
        try:
            if workers.ray:
                ray.init(address=workers.ray, logging_level="warning")
            else:
                ray.init(num_cpus=workers.jobs or os.cpu_count(), include_dashboard=False, logging_level="warning")
        except (ConnectionError, ValueError, RuntimeError) as error:
            raise InputError("--ray", f"cannot connect to the Ray cluster at {workers.ray!r} ({error})") from None
    try:
        yield _RayPool(ray, max(1, int(ray.cluster_resources().get("CPU", 1))))
    finally:
        if started:
            ray.shutdown()
