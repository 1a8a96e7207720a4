"""Where a stage's per-frame and per-pair work runs: in its process, a local process pool, or Dask.

A stage hands the executor a *chunk function* and its items (frames, pairs, or any
list of task inputs, such as the chunks of a route to map)::

    with executor.start(params.executor) as ex:
        feats = ex.map(features.extract_images, images, setup=Setup(features.worker_extractor, conf),
                       desc="extract", unit="frame")

The items are cut into chunks (``chunk_size``); each chunk is one task,
``fn(state, chunk) -> list`` with one result per item. The results come back in
the order of the items, whatever the backend and however many workers, and the
stage writes them exactly as it would have computed them in its own process, so
the artifacts (and their DVC hashes) do not depend on the executor.

``state`` is what every task of a stage shares and is costly to build (an ONNX
session, a SIFT extractor): a :class:`Setup` says how to build it (a module-level
factory and plain, picklable arguments); each worker builds it once, on its first
task, and keeps it for the next ones (:func:`worker_state`; cached by the factory
and its arguments, so another config gets its own). Factories take a keyword
``threads``: the number of threads the state's libraries may use inside a worker
(``library_threads``), or None in the stage's own process (as configured).

Backends (``params.executor``, ``conf/executor/{local,dask}.yaml``):

- ``local`` (default): a pool of ``workers`` processes on this machine (default: the
  usable cores); ``workers: 1`` runs every task in the stage's process, no pool (the
  behaviour before the executor). Inside a worker, OpenCV, BLAS (threadpoolctl), SIFT
  and onnxruntime use ``library_threads`` threads, so that the pool supplies the
  parallelism;
- ``dask``: the workers of a running ``dask.distributed`` scheduler (``address``), or a
  ``LocalCluster`` started by the stage (``n_workers``, ``threads_per_worker``,
  ``processes``) when no address is given.

Task inputs carry the data, not paths: image files travel as their bytes
(:class:`drivesfm.io.ImageFile`), features as arrays. A worker on another machine
therefore needs no copy of the stage's files, only the model files named in the
config (``segment.onnx.path``, ``refine.dense_features.onnx.path``), opened at that
path relative to the worker's working directory, and the same ``drivesfm`` code
(checked when a stage connects: :func:`code_digest`).

An error in a task (an :class:`~drivesfm.io.InputError` naming a corrupt image) is
raised in the stage as the same exception, the remaining tasks are cancelled, and the
stage's atomic output is removed as for any other error.

The executor cannot change a result, so no stage declares it as a DVC param:
switching it re-runs nothing (``dvc exp run -f -S executor=dask`` re-runs on the
cluster). See docs/architecture.md#executor.
"""
from __future__ import annotations

import concurrent.futures as cf
import hashlib
import itertools
import logging
import math
import os
import pickle
import signal
import threading
import time
from collections import OrderedDict
from collections.abc import Iterable, Sized
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

from .config import ConfigError, boolean, choice, integer, merge, optional, string

log = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "backend": "local",       # local | dask
    "workers": None,          # local: worker processes; null = usable cores; 1 = in the stage's process
    "chunk_size": None,       # frames or pairs per task; null = about 4 tasks per worker, 1 to 16
    "library_threads": 1,     # threads of OpenCV, BLAS, SIFT and onnxruntime inside a worker
    "address": None,          # dask: a running scheduler (tcp://host:8786); null = a LocalCluster
    "n_workers": None,        # dask LocalCluster: worker processes; null = usable cores
    "threads_per_worker": 1,  # dask LocalCluster: tasks each worker runs at once
    "processes": True,        # dask LocalCluster: false runs the workers as threads of the stage
}
rules = {
    "backend": choice("local", "dask"),
    "workers": optional(integer(min=1)),
    "chunk_size": optional(integer(min=1)),
    "library_threads": integer(min=1),
    "address": optional(string(r"[a-z0-9+]+://\S+", "a scheduler address such as tcp://host:8786")),
    "n_workers": optional(integer(min=1)),
    "threads_per_worker": integer(min=1),
    "processes": boolean(),
}
#: Keys that only one backend reads (a changed value under the other backend is an error).
_BACKEND_KEYS = {"local": ("workers",), "dask": ("address", "n_workers", "threads_per_worker",
                                                  "processes")}
_CLUSTER_KEYS = ("n_workers", "threads_per_worker", "processes")  # LocalCluster only

#: Most items per task when ``chunk_size`` is null, and the tasks per worker it aims at.
AUTO_MAX_CHUNK = 16
AUTO_TASKS_PER_WORKER = 4


def load_conf(conf: Mapping[str, Any] | None = None, where: str = "executor"):
    """The executor config, checked: settings of the other backend are errors naming the key."""
    c = merge(default_conf, conf, where=where, rules=rules)
    for backend, keys in _BACKEND_KEYS.items():
        for key in keys:
            if backend != c.backend and c[key] != default_conf[key]:
                raise ConfigError(f"{where}.{key}: a setting of backend {backend}, but the backend "
                                  f"is {c.backend} (-S {where}={backend})")
    if c.address is not None:
        for key in _CLUSTER_KEYS:
            if c[key] != default_conf[key]:
                raise ConfigError(f"{where}.{key}: sets up the LocalCluster, which is not started "
                                  f"when {where}.address is given ({c.address})")
    return c


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


# --------------------------------------------------------------------------- worker state

@dataclass(frozen=True)
class Setup:
    """How a worker builds the state that every task of a stage shares: ``factory(*args, threads=n)``.

    ``factory`` is a module-level callable and ``args`` plain picklable values (dicts,
    lists, numbers, strings), so the setup travels with every task at little cost and
    is the worker's cache key.
    """

    factory: Callable[..., Any]
    args: tuple = ()
    key: str = field(init=False, repr=False, compare=False)

    def __init__(self, factory: Callable[..., Any], *args: Any):
        object.__setattr__(self, "factory", factory)
        object.__setattr__(self, "args", args)
        blob = pickle.dumps((factory.__module__, factory.__qualname__, args))
        object.__setattr__(self, "key", hashlib.sha256(blob).hexdigest())

    def __reduce__(self):
        return (Setup, (self.factory, *self.args))


#: Worker states kept per thread (least recently used beyond that are dropped).
MAX_STATES = 4
_local = threading.local()


def worker_state(setup: Setup | None, threads: int | None) -> Any:
    """The state ``setup`` describes, built on this worker thread's first task and then reused."""
    if setup is None:
        return None
    cache: OrderedDict = getattr(_local, "states", None)
    if cache is None:
        cache = _local.states = OrderedDict()
    key = (setup.key, threads)
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    state = setup.factory(*setup.args, threads=threads)
    cache[key] = state
    while len(cache) > MAX_STATES:
        cache.popitem(last=False)
    return state


def clear_worker_states() -> None:
    """Drop this thread's cached states (tests; a worker process drops them when it ends)."""
    _local.states = OrderedDict()


# --------------------------------------------------------------------------- in a worker

_limited_threads: int | None = None


def limit_process_threads(threads: int) -> None:
    """Make this process's thread pools (OpenCV, BLAS/OpenMP) use ``threads`` threads."""
    global _limited_threads
    if _limited_threads == threads:
        return
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)  # libraries loaded later
    import cv2
    from threadpoolctl import threadpool_limits

    cv2.setNumThreads(threads)
    threadpool_limits(threads)
    _limited_threads = threads


def _run_task(fn: Callable, setup: Setup | None, chunk: list, threads: int | None,
              client_pid: int) -> list:
    """One task, where it runs: ``fn(state, chunk)``, one result per item."""
    if threads is not None and os.getpid() != client_pid:
        limit_process_threads(threads)  # a worker process (not threads of the stage's own)
    out = list(fn(worker_state(setup, threads), chunk))
    if len(out) != len(chunk):
        raise RuntimeError(f"{fn.__module__}.{fn.__qualname__} returned {len(out)} results "
                           f"for a chunk of {len(chunk)} items")
    return out


def _init_pool_worker(threads: int, parent_pid: int) -> None:
    """Pool worker start: Ctrl-C is the stage's to handle; end when the stage is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    limit_process_threads(threads)
    parent = os.getppid()

    def watch() -> None:  # a killed stage (SIGKILL) leaves no orphaned worker behind
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="drivesfm-parent-watch").start()


def _call_state(state: Any, fns: list[Callable]) -> list:
    return [fn(state) for fn in fns]


def code_digest() -> str:
    """SHA-256 of the ``drivesfm`` package's Python sources (names and bytes)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


# --------------------------------------------------------------------------- backends

class _InProcess:
    """Every task in the stage's process, one after the other (``workers: 1``)."""

    name = "in-process"
    threads = None  # libraries keep their configured thread counts

    def __init__(self):
        self.parallelism = 1

    def submit(self, *args) -> cf.Future:
        future: cf.Future = cf.Future()
        try:
            future.set_result(_run_task(*args))
        except Exception as err:  # noqa: BLE001 - delivered by future.result(), as from a worker
            future.set_exception(err)
        return future

    @staticmethod
    def wait_first(futures) -> set:
        return cf.wait(futures, return_when=cf.FIRST_COMPLETED).done

    def close(self, failed: bool) -> None:
        pass


class _ProcessPool(_InProcess):
    """``workers`` processes on this machine (concurrent.futures, forkserver start)."""

    def __init__(self, workers: int, threads: int, preload: list[str]):
        import multiprocessing

        self.name = f"local pool of {workers} processes"
        self.parallelism, self.threads = workers, threads
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["drivesfm.executor", *preload])
        self.pool = cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_pool_worker,
                                           initargs=(threads, os.getpid()))

    def submit(self, *args) -> cf.Future:
        return self.pool.submit(_run_task, *args)

    def close(self, failed: bool) -> None:
        if failed:  # do not wait for the tasks still running: end the workers
            processes = getattr(self.pool, "_processes", None) or {}
            for proc in list(processes.values()):
                proc.kill()  # not SIGTERM: pycolmap's failure handler would print a stack trace
            for proc in list(processes.values()):
                proc.join(timeout=10)  # gone before the caller removes the output they wrote into
        self.pool.shutdown(wait=True, cancel_futures=True)


#: Seconds to wait for a dask scheduler's handshake, and for its first worker.
CONNECT_TIMEOUT_S, WORKER_TIMEOUT_S = 20.0, 30.0


def _connect(distributed, address: str, timeout_s: float):
    """A ``distributed.Client`` of the scheduler at ``address``, or a ConfigError within ``timeout_s`` + 5 s.

    A service that accepts the TCP connection but is not a dask scheduler (an HTTP server, say)
    never completes the handshake, and the client waits on it past its own timeout; so the client
    is made in a daemon thread and given up on after the deadline.
    """
    result: dict[str, Any] = {}

    def make() -> None:
        try:
            result["client"] = distributed.Client(address, timeout=f"{timeout_s:g}s")
        except BaseException as err:  # noqa: BLE001 - reported below
            result["error"] = err

    thread = threading.Thread(target=make, name="dask-connect", daemon=True)
    thread.start()
    thread.join(timeout_s + 5.0)
    if "client" in result:
        return result["client"]
    what = (f"no dask scheduler answers at {address} ({result['error']})" if "error" in result else
            f"{address} accepts connections but answers no dask handshake within {timeout_s + 5:g} s "
            "(is it a dask scheduler?)")
    raise ConfigError(f"executor.address: {what}; start one with `dask scheduler` or set "
                      "executor.address: null for a local cluster")


class _Dask:
    """A dask.distributed scheduler at ``address``, or a LocalCluster for this stage."""

    def __init__(self, conf, threads: int):
        import distributed

        self._distributed = distributed
        self.threads = threads
        self.cluster = None
        if conf.address:
            self.client = _connect(distributed, conf.address, CONNECT_TIMEOUT_S)
            self.name = f"dask scheduler {conf.address}"
        else:
            n = conf.n_workers or usable_cores()
            self.cluster = distributed.LocalCluster(
                n_workers=n, threads_per_worker=int(conf.threads_per_worker),
                processes=bool(conf.processes), dashboard_address=None,
                silence_logs=logging.WARNING)
            self.client = distributed.Client(self.cluster)
            self.name = (f"dask LocalCluster of {n} {'processes' if conf.processes else 'threads'}"
                         f" x {conf.threads_per_worker} threads")
        try:
            self._check_workers(conf.address)
        except BaseException:
            self.close(failed=True)
            raise
        self.parallelism = max(1, sum(self.client.nthreads().values()))

    def _check_workers(self, address: str | None) -> None:
        """The workers exist and run this ``drivesfm`` (the tasks call its functions)."""
        if address and not self.client.nthreads():
            try:
                self.client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S)
            except TimeoutError:  # distributed's WorkerStartTimeoutError is one
                raise ConfigError(f"executor.address {address}: the dask scheduler has no worker (none joined "
                                  f"within {WORKER_TIMEOUT_S:g} s); start one in the repository root with "
                                  f"`PYTHONPATH=$PWD dask worker {address}`") from None
        try:
            digests = self.client.run(code_digest)
        except ModuleNotFoundError as err:
            raise ConfigError(f"executor.address {address}: a dask worker cannot import drivesfm "
                              f"({err}); start the workers in the repository root with "
                              "PYTHONPATH=$PWD") from None
        mine = code_digest()
        stale = sorted(w for w, d in digests.items() if d != mine)
        if stale:
            raise ConfigError(f"executor.address {address}: worker(s) {', '.join(stale)} run a "
                              "drivesfm whose code differs from this stage's; restart them from "
                              "this checkout")

    def submit(self, *args):
        return self.client.submit(_run_task, *args, pure=False)

    def wait_first(self, futures) -> set:
        return set(self._distributed.wait(list(futures), return_when="FIRST_COMPLETED").done)

    def close(self, failed: bool) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


# --------------------------------------------------------------------------- the executor

class Executor:
    """Runs chunk functions over items on the configured backend; results in input order.

    Use it as a context manager (:func:`start`): the pool or cluster starts with the
    first task that needs it and is shut down on exit (at once, killing running
    tasks, when the block fails).
    """

    def __init__(self, conf: Mapping[str, Any] | None = None):
        self.conf = load_conf(conf)
        self._backend = None
        self._client_pid = os.getpid()

    # -- lifetime
    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(failed=exc_type is not None)

    def close(self, failed: bool = False) -> None:
        if self._backend is not None:
            backend, self._backend = self._backend, None
            backend.close(failed)

    @property
    def parallelism(self) -> int:
        """Tasks that can run at once (before start: as configured)."""
        if self._backend is not None:
            return self._backend.parallelism
        c = self.conf
        if c.backend == "local":
            return c.workers or usable_cores()
        if c.address:
            return self._start([]).parallelism
        return (c.n_workers or usable_cores()) * int(c.threads_per_worker)

    @property
    def in_process(self) -> bool:
        """Whether every task runs in this process, one after the other."""
        return self.conf.backend == "local" and self.parallelism == 1

    def open(self, preload: Sequence[str] = ()) -> "Executor":
        """Start the pool or cluster now (else the first task that needs it starts it).

        ``preload``: modules a pool's worker processes import before their first task.
        """
        self._start(sorted(preload))
        return self

    def _start(self, preload: list[str]):
        if self._backend is None:
            c = self.conf
            if c.backend == "dask":
                self._backend = _Dask(c, int(c.library_threads))
            elif (c.workers or usable_cores()) == 1:
                self._backend = _InProcess()
            else:
                self._backend = _ProcessPool(c.workers or usable_cores(), int(c.library_threads),
                                             preload)
            log.info("executor: %s", self._backend.name)
        return self._backend

    def chunk_size(self, total: int | None) -> int:
        """Items per task: ``chunk_size``, or about 4 tasks per worker (1 to 16 items)."""
        if self.conf.chunk_size is not None:
            return int(self.conf.chunk_size)
        if total is None:
            return AUTO_MAX_CHUNK
        per = math.ceil(total / (AUTO_TASKS_PER_WORKER * self.parallelism))
        return max(1, min(AUTO_MAX_CHUNK, per))

    # -- running
    def imap(self, fn: Callable[[Any, list], Sequence], items: Iterable, setup: Setup | None = None,
             desc: str | None = None, unit: str = "item") -> Iterator:
        """``fn(state, chunk)`` over chunks of ``items``; yields the results one per item, in order.

        ``items`` may be a generator: it is read as tasks are submitted, at most two
        tasks per worker ahead of the results, so inputs and results in flight stay
        bounded. ``desc`` shows a progress bar that advances as chunks complete.
        """
        from .progress import progress

        total = len(items) if isinstance(items, Sized) else None
        size = self.chunk_size(total)
        chunks = _chunks(iter(items), size)
        if total is not None and total <= size and self._backend is None:
            backend = _InProcess()  # one task: not worth starting workers for
        else:
            backend = self._start(sorted({fn.__module__} | ({setup.factory.__module__}
                                                            if setup else set())))
        window = 2 * max(1, backend.parallelism)
        bar = progress(None, total=total, desc=desc, unit=unit) if desc else None
        pending: dict = {}   # future -> (index, number of items)
        done: dict = {}      # index -> results, until their turn comes
        submitted = emitted = 0
        try:
            while True:
                while len(pending) + len(done) < window:
                    chunk = next(chunks, None)
                    if chunk is None:
                        break
                    future = backend.submit(fn, setup, chunk, backend.threads, self._client_pid)
                    pending[future] = (submitted, len(chunk))
                    submitted += 1
                if not pending and not done:
                    return
                for future in backend.wait_first(pending) if pending else ():
                    index, n = pending.pop(future)
                    done[index] = future.result()  # a task's error is raised here, as it was raised
                    if bar is not None:
                        bar.update(n)
                while emitted in done:
                    yield from done.pop(emitted)
                    emitted += 1
        finally:
            for future in pending:
                future.cancel()
            if bar is not None:
                bar.close()

    def map(self, fn: Callable[[Any, list], Sequence], items: Iterable, setup: Setup | None = None,
            desc: str | None = None, unit: str = "item") -> list:
        """:meth:`imap` as a list."""
        return list(self.imap(fn, items, setup, desc, unit))

    def call(self, fn: Callable[[Any], Any], setup: Setup) -> Any:
        """``fn(state)`` once, on a worker (or in this process): e.g. to describe the state."""
        return self.map(_call_state, [fn], setup)[0]



class lazy(Sized, Iterable):  # noqa: N801 - used like a function, as map()
    """``fn`` of each input, computed as the executor consumes it (e.g. reading a file's bytes).

    Has a length, so the executor knows how many items there are (chunking, progress).
    """

    def __init__(self, fn: Callable[[Any], Any], inputs: Sequence):
        self.fn, self.inputs = fn, inputs

    def __len__(self) -> int:
        return len(self.inputs)

    def __iter__(self) -> Iterator:
        return map(self.fn, self.inputs)


def _chunks(it: Iterator, size: int) -> Iterator[list]:
    while chunk := list(itertools.islice(it, size)):
        yield chunk


def start(conf: Mapping[str, Any] | None = None) -> Executor:
    """The executor of ``params.executor`` (use as ``with executor.start(params.executor) as ex``)."""
    return Executor(conf)


def in_process() -> Executor:
    """An executor that runs everything in this process (library calls given no executor)."""
    return Executor({"workers": 1})


__all__ = ["default_conf", "rules", "load_conf", "Setup", "Executor", "start", "in_process", "lazy",
           "worker_state", "usable_cores", "code_digest"]
