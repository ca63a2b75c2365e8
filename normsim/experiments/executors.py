"""Where a sweep's jobs run: in this process, one after another, or as Ray tasks.

Both run ``execute`` (here) on the same ``Job`` objects, so they give the same numbers for
the same seeds; results always come back to the driver, which alone writes ``OUT/jobs``
(a ``train`` job's model folder is written where the job runs).
"""
from __future__ import annotations

import copy
import json
import logging
import signal
import time
import traceback
from collections import deque
from pathlib import Path
from typing import Any

from normsim.errors import NormsimError
from normsim.experiments.jobs import Executor, Job, Outcome, finite
from normsim.experiments.tasks import TASKS

EXECUTORS = ("serial", "ray")
RAY_MISSING = "the ray executor needs Ray: pip install 'normsim[ray]' (or pip install 'ray>=2.9')"


def execute(job: Job, workdir: str) -> Outcome:
    """Run one job where it lands (this process or a Ray worker): errors come back as data."""
    import platform

    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the same arithmetic wherever a job runs (and no oversubscription)
    start = time.perf_counter()
    try:
        result = task_function(job.task)(copy.deepcopy(job), Path(workdir))  # a task may not alter its job
        if not isinstance(result, dict):
            raise TypeError(f"task {job.task!r} returned {type(result).__name__}, not a dict")
        # Through JSON here, so that a fresh result equals the one a resumed sweep reads back.
        return Outcome(result=json.loads(json.dumps(finite(result))), seconds=time.perf_counter() - start,
                       host=platform.node())
    except Exception as error:
        return Outcome(error=f"{type(error).__name__}: {error}", trace=traceback.format_exc(),
                       seconds=time.perf_counter() - start, host=platform.node())
    finally:
        torch.set_num_threads(threads)


def task_function(name: str):
    """A built-in task (``tasks.TASKS``) or ``"package.module:function"``, imported where the job runs."""
    import importlib

    if name in TASKS:
        return TASKS[name]
    module, sep, attribute = name.partition(":")
    if not sep:
        raise KeyError(f"unknown task {name!r}: use one of {', '.join(TASKS)} or 'package.module:function'")
    return getattr(importlib.import_module(module), attribute)


class SerialExecutor:
    """Each job in this process, in the order submitted."""

    name = "serial"
    slots = 1

    def __init__(self) -> None:
        self._queue: deque[tuple[Job, str]] = deque()

    def submit(self, job: Job, workdir: str) -> None:
        self._queue.append((job, workdir))

    def next_done(self) -> tuple[Job, Outcome]:
        job, workdir = self._queue.popleft()
        return job, execute(job, workdir)

    def close(self) -> None:
        self._queue.clear()


class RayExecutor:
    """Each job a Ray task with one CPU: a local Ray by default, an existing cluster given its address.

    Jobs beyond the cluster's CPUs wait in the sweep's queue (so progress shows what really
    runs). Ray's own retries are off: the sweep retries a failed job, whatever failed
    (the job's code, or its worker process dying), and reports it the same way as serially.
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise NormsimError(RAY_MISSING, field="--executor") from None
        self._ray, self._address, self._num_cpus = ray, address, num_cpus
        self._task: Any = None  # Ray starts on the first job: a fully resumed sweep needs none
        self._owns_ray = False
        self._slots = 0
        self._pending: dict[Any, Job] = {}
        self._sigint: Any = None

    def _start(self) -> None:
        ray = self._ray
        if not ray.is_initialized():
            local = self._address is None
            self._sigint = signal.getsignal(signal.SIGINT)  # Ray installs its own; ours comes back in close()
            try:
                # num_cpus None: Ray counts the CPUs this process may use (cgroup quotas, affinity)
                ray.init(address=self._address, num_cpus=self._num_cpus if local else None,
                         include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                         # every worker does single-threaded arithmetic, like the serial run
                         runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                                                   "MKL_NUM_THREADS": "1"}})
            except Exception as error:  # no cluster at that address, or Ray cannot start here
                where = f"the Ray cluster at {self._address}" if self._address else "a local Ray"
                raise NormsimError(f"cannot start or reach {where}: {type(error).__name__}: {error}",
                                   field="--address" if self._address else "--executor") from None
            self._owns_ray = True
        self._task = ray.remote(num_cpus=1, max_retries=0)(execute)
        self._slots = max(1, int(ray.cluster_resources().get("CPU", 1)))

    @property
    def slots(self) -> int:
        if self._task is None:
            self._start()
        return self._slots

    def submit(self, job: Job, workdir: str) -> None:
        if self._task is None:
            self._start()
        self._pending[self._task.remote(job, workdir)] = job

    def next_done(self) -> tuple[Job, Outcome]:
        ready, _ = self._ray.wait(list(self._pending), num_returns=1)
        job = self._pending.pop(ready[0])
        try:
            return job, self._ray.get(ready[0])
        except self._ray.exceptions.RayError as error:  # the worker died, or Ray lost the task
            text = str(error)
            return job, Outcome(error=f"{type(error).__name__}: {text.splitlines()[0] if text else ''}", trace=text)

    def close(self) -> None:
        for ref in self._pending:
            self._ray.cancel(ref, force=True)
        self._pending.clear()
        if self._owns_ray:
            self._ray.shutdown()
            self._owns_ray, self._task = False, None
            if self._sigint is not None:
                signal.signal(signal.SIGINT, self._sigint)


def make_executor(name: str = "serial", address: str | None = None, num_cpus: int | None = None) -> Executor:
    if name == "serial":
        if address:
            raise NormsimError("--address needs --executor ray", field="--address")
        return SerialExecutor()
    if name == "ray":
        return RayExecutor(address, num_cpus)
    raise NormsimError(f"unknown executor {name!r} (known: {', '.join(EXECUTORS)})", field="--executor")
