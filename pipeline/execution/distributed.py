"""The Ray backend: the data stage's trajectory chunks and the benchmark's runs as Ray tasks.

Both stages are embarrassingly parallel, so past one machine they run on Ray, an existing engine
that schedules tasks over a cluster, rather than on a pool of our own. The in-process paths
(``pipeline.data.generate``'s native rollout threads, ``pipeline.execution.local``'s process pool) stay as they
are; this module only supplies the two pieces they accept from outside:

- ``ray_chunks``: a chunk source for ``data.generate_file``. The plan is drawn once in the driver;
  each task simulates a contiguous piece of one split with ``simulate.simulate`` on one thread;
  the driver writes the pieces strictly in plan order into the same atomic ``pipeline.data.writer.Writer``.
  Every trajectory starts with a cold warm start, so the arrays are bit for bit those of the
  in-process backend under the same config.
- ``ray_map``: a mapper for ``benchmark.run_dataset``: each training run (or seed folder's
  evaluation) is a task with one CPU that writes its own folder; a finished run is skipped by the
  job itself, exactly as in-process.

Memory stays bounded on both: ``ordered`` keeps at most ``RayConfig.max_in_flight`` tasks
submitted and not yet consumed (running, queued or finished and waiting for their turn).

The backend is not recorded in the dataset: the file is a function of (model, config) alone, the
same bits either way, and a field that differed between backends would only break that equality.

On a cluster the workers need this package (the same versions: MuJoCo's bits depend on them) and
the benchmark's dataset and output folders on a shared path; see the README's "Scaling".
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import os
import signal
import socket
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pipeline.sim import simulate
from pipeline.sim.models import Model
from pipeline.sim.plan import DataConfig, Plan, present_splits

INSTALL_HINT = "the ray backend needs Ray: install the ray extra: pip install -e '.[ray]'"
PROBE_TIMEOUT_S = 5.0  # an address that does not answer a TCP connect in this long is unreachable


@dataclasses.dataclass(frozen=True)
class RayConfig:
    """Where and how the Ray backend runs; none of it changes a result, only how it is computed."""

    address: str | None = None  # None: start a local instance; "auto", "HOST:PORT" or "ray://HOST:PORT"
    num_cpus: int | None = None  # CPUs of a local instance (None: every core); a cluster has its own
    # Trajectories per data task: small enough to spread a few dozen over the workers evenly, large
    # enough that a task's fixed overhead is small against its simulation time.
    chunk: int = 2
    max_in_flight: int = 0  # tasks submitted and not yet consumed; 0: two per CPU of the cluster

    def __post_init__(self) -> None:
        if self.chunk < 1:
            raise ValueError(f"chunk must be >= 1 trajectory, got {self.chunk}")
        if self.max_in_flight < 0:
            raise ValueError(f"max_in_flight must be >= 0 (0: two per CPU), got {self.max_in_flight}")
        if self.num_cpus is not None and self.num_cpus < 1:
            raise ValueError(f"num_cpus must be >= 1, got {self.num_cpus}")


def _import_ray():
    # Ray's native crash reporter takes SIGTERM too, and aborts the driver (exit 134, no cleanup); it is
    # read when Ray is imported. Set the variable to 0 to keep it, e.g. to debug a crashing worker.
    os.environ.setdefault("RAY_DISABLE_FAILURE_SIGNAL_HANDLER", "1")
    try:
        import ray
    except ImportError:
        raise RuntimeError(INSTALL_HINT) from None
    return ray


def _probe(address: str) -> None:
    """Fails fast, in one line, where ``ray.init`` would retry an unreachable address for a minute."""
    if address == "auto":
        return  # ray.init finds the local cluster itself and says so at once when there is none
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--address must be auto, HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=PROBE_TIMEOUT_S).close()
    except OSError as err:
        raise RuntimeError(f"cannot reach the Ray cluster at {address}: {err}") from None


@contextlib.contextmanager
def _sigterm_held(ray: Any) -> Iterator[None]:
    """Holds SIGTERM while Ray starts, and hands it to the caller's handler (the CLI's, which cleans up
    and exits 143) once Ray is up.

    ``ray.init`` installs a handler of its own (``sys.exit``); one that runs halfway through its
    start-up can leave it waiting forever. Here Ray's installs are redirected to a handler that only
    notes the signal, and the caller's is put back afterwards.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    handler, held = signal.getsignal(signal.SIGTERM), []

    def hold(signum: int, frame: object) -> None:
        held.append(signum)

    utils = ray._private.utils  # where ray 2.58 installs its handlers from (pinned in pyproject)
    install = utils.set_sigterm_handler
    utils.set_sigterm_handler = lambda _: signal.signal(signal.SIGTERM, hold)
    signal.signal(signal.SIGTERM, hold)
    try:
        yield
    finally:
        utils.set_sigterm_handler = install
        signal.signal(signal.SIGTERM, handler)
        if held:
            signal.raise_signal(signal.SIGTERM)


@contextlib.contextmanager
def connect(cfg: RayConfig = RayConfig()) -> Iterator[Any]:
    """Ray, initialised for the block: a local instance, or the cluster at ``cfg.address``.

    Re-entrant: inside an already initialised Ray (an enclosing ``connect``, or a test's instance)
    it uses that one and leaves it running.

    Raises:
        RuntimeError: Ray is not installed, or the address cannot be reached.
        ValueError: a malformed address.
    """
    ray = _import_ray()
    if cfg.address is not None:
        _probe(cfg.address)
    if ray.is_initialized():
        yield ray
        return
    with _sigterm_held(ray):
        try:
            ray.init(address=cfg.address, num_cpus=cfg.num_cpus if cfg.address is None else None,
                     include_dashboard=False, logging_level="warning")
        except ConnectionError as err:
            raise RuntimeError(f"cannot reach the Ray cluster at {cfg.address}: {err}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus(ray: Any) -> int:
    """CPUs of the cluster Ray is connected to (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def ordered(ray: Any, submissions: Iterable[Callable[[], Any]], limit: int, *,
            on_flight: Callable[[int], None] | None = None) -> Iterator[Any]:
    """The results of tasks in submission order, with at most ``limit`` of them in flight.

    Args:
        ray: the initialised ``ray`` module.
        submissions: each submits one task and returns its ``ObjectRef``; called lazily, so that
            a task is submitted only when there is room.
        limit: tasks submitted and not yet yielded (running, queued, or finished out of turn and
            held in the object store): the bound on memory.
        on_flight: called with the number in flight after each submission (a test's probe).

    A consumer that stops early (an exception, Ctrl-C, SIGTERM) should close the generator
    (``contextlib.closing``): the tasks still in flight are then cancelled.
    """
    if limit < 1:
        raise ValueError(f"limit must be >= 1, got {limit}")
    pending: collections.deque = collections.deque()
    todo = iter(submissions)
    try:
        while True:
            for submit in todo:
                pending.append(submit())
                if on_flight is not None:
                    on_flight(len(pending))
                if len(pending) >= limit:
                    break
            if not pending:
                return
            yield ray.get(pending.popleft())
    finally:  # normal end: nothing is pending; otherwise stop the rest now, not after they finish
        for ref in pending:
            ray.cancel(ref, force=True)


# ----------------------------------------------------------------------------- data


@dataclasses.dataclass(frozen=True)
class _ShippedModel:
    """A model as its compiled binary (MJB), which rebuilds the exact ``MjModel``.

    The project's models are simulated as their MJCF text compiles (``models.load``), but a model
    whose text does not compile alone (mesh files beside it) keeps its spec's compile, which the
    text would not rebuild; the binary is exact for every model and needs no files on the worker.
    """

    name: str
    path: str
    xml: str
    sha256: str
    mjb: bytes

    @classmethod
    def of(cls, model: Model) -> _ShippedModel:
        buffer = np.zeros(mujoco.mj_sizeModel(model.mj), dtype=np.uint8)
        mujoco.mj_saveModel(model.mj, None, buffer)
        return cls(model.name, str(model.path), model.xml, model.sha256, buffer.tobytes())

    def model(self) -> Model:
        mj = mujoco.MjModel.from_binary_path("model.mjb", {"model.mjb": self.mjb})
        return Model(name=self.name, path=Path(self.path), xml=self.xml, sha256=self.sha256, mj=mj)


_WORKER_MODELS: dict[str, Model] = {}  # per worker process: a model is rebuilt once, not per chunk


def _simulate_piece(shipped: _ShippedModel, qpos0: np.ndarray, qvel0: np.ndarray, ctrl: np.ndarray,
                    record_every: int) -> dict[str, np.ndarray]:
    """One task: trajectories of one split on one thread (the task holds one CPU)."""
    model = _WORKER_MODELS.get(shipped.sha256)
    if model is None:
        _WORKER_MODELS.clear()
        model = _WORKER_MODELS[shipped.sha256] = shipped.model()
    return simulate.simulate(model, qpos0, qvel0, ctrl, record_every=record_every, threads=1)


def pieces(p: Plan, chunk: int) -> list[tuple[str, int, int]]:
    """The plan cut into (split, lo, hi) pieces of at most ``chunk`` trajectories, in plan order.

    A piece never straddles two splits, so each task's result goes into the writer as it is.
    """
    return [(split, lo, min(lo + chunk, len(p.qpos0[split]))) for split in present_splits(p)
            for lo in range(0, len(p.qpos0[split]), chunk)]


def ray_chunks(cfg: RayConfig = RayConfig(), *, on_flight: Callable[[int], None] | None = None
               ) -> Callable[[Model, DataConfig, Plan], Iterator[tuple[str, int, int, dict[str, np.ndarray]]]]:
    """A chunk source for ``data.generate_file`` that simulates on Ray.

    Args:
        cfg: where Ray runs, the trajectories per task and the in-flight bound.
        on_flight: called with the number of tasks in flight after each submission.

    Returns:
        ``chunks(model, data_cfg, plan)`` yielding ``(split, lo, hi, arrays)`` in plan order, as
        ``simulate.generate_chunks`` does; closing it cancels the tasks in flight.
    """
    def chunks(model: Model, data_cfg: DataConfig, p: Plan) -> Iterator[tuple[str, int, int, dict[str, np.ndarray]]]:
        with connect(cfg) as ray:
            task = ray.remote(num_cpus=1)(_simulate_piece)
            shipped = ray.put(_ShippedModel.of(model))  # once into the object store, not once per task
            todo = pieces(p, cfg.chunk)
            submissions = (lambda s=s, lo=lo, hi=hi: task.remote(shipped, p.qpos0[s][lo:hi], p.qvel0[s][lo:hi],
                                                                  p.ctrl[s][lo:hi], data_cfg.record_every)
                           for s, lo, hi in todo)
            limit = cfg.max_in_flight or 2 * cluster_cpus(ray)
            with contextlib.closing(ordered(ray, submissions, limit, on_flight=on_flight)) as results:
                for (split, lo, hi), arrays in zip(todo, results, strict=True):
                    yield split, lo, hi, arrays

    return chunks


# ----------------------------------------------------------------------------- benchmark


def ray_map(cfg: RayConfig = RayConfig()) -> Callable[[Callable[[Any], Any], Sequence[Any], int], list]:
    """A mapper for ``benchmark.run_dataset``: ``fn`` over ``items`` as Ray tasks of one CPU each.

    The ``workers`` argument of the local pool is not used: Ray runs as many at once as the
    cluster has CPUs. ``fn`` must be importable on the workers (the benchmark's job functions are).
    """
    def mapper(fn: Callable[[Any], Any], items: Sequence[Any], workers: int,
               done: Callable[[int], None] | None = None) -> list:
        with connect(cfg) as ray:
            task = ray.remote(num_cpus=1)(fn)
            limit = cfg.max_in_flight or 2 * cluster_cpus(ray)
            submissions = (lambda item=item: task.remote(item) for item in items)
            out = []
            with contextlib.closing(ordered(ray, submissions, limit)) as results:
                for i, result in enumerate(results):  # in submission order: done(i) as each is collected
                    out.append(result)
                    if done is not None:
                        done(i)
            return out

    return mapper
