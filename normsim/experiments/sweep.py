"""Sweeps: many independent jobs, each run once, its result saved the moment it finishes.

A *job* is one (task, scenario, learner, objects, seed, settings) point of a figure or a
benchmark; its task (a name in ``tasks.TASKS``, or ``"package.module:function"`` for your
own) turns it into a JSON-able result. A *chain* is a
sequence of jobs run in order that stops early when a result says ``"stop"`` (Fig. 6
grows the number of objects until a learner passes its budget); most chains are one job.

``run_sweep`` hands ready jobs to an executor (``executors.SerialExecutor`` or
``executors.RayExecutor``), retries a failing job ``retries`` times, and writes each result
to ``OUT/jobs/JOB_ID.json`` atomically as it arrives, so a killed sweep keeps what it
finished and ``resume=True`` runs only what is missing. The job id ends in a digest of the
job's whole specification: a changed setting is a different job, never a stale result.
"""
from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence


from normsim.errors import NormsimError
from normsim.experiments.executors import make_executor
from normsim.experiments.jobs import Executor, Job, Outcome, finite
from normsim.files import FileRefused, folder_lock, write_atomic
from normsim.progress import progress as progress_bar

__all__ = ["Job", "Outcome", "Executor", "finite", "SweepOptions", "SweepResult", "run_sweep", "sweep", "single_jobs",
           "require_complete", "ResultStore"]

RESULT_FORMAT = 1


class ResultStore:
    """``FOLDER/JOB_ID.json`` per finished job, ``JOB_ID.failed.json`` per job that ran out of retries."""

    def __init__(self, folder: Path):
        self.folder = folder

    def _path(self, job: Job, suffix: str = ".json") -> Path:
        return self.folder / f"{job.id}{suffix}"

    def saved(self) -> list[Path]:
        # "[!.]": not the hidden temp file of a write that a kill cut short (write_atomic's)
        return sorted(p for p in self.folder.glob("[!.]*.json") if not p.name.endswith(".failed.json")) \
            if self.folder.is_dir() else []

    def load(self, job: Job) -> dict[str, Any] | None:
        """The stored record of this very job, or None (missing, unreadable or another job's)."""
        try:
            record = json.loads(self._path(job).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        ok = isinstance(record, dict) and record.get("format") == RESULT_FORMAT and record.get("job") == job.spec()
        return record if ok and isinstance(record.get("result"), dict) and _well_formed(job, record["result"]) else None

    def save(self, job: Job, outcome: Outcome, attempts: int) -> dict[str, Any]:
        self.folder.mkdir(parents=True, exist_ok=True)
        record = {"format": RESULT_FORMAT, "job": job.spec(), "attempts": attempts, "seconds": outcome.seconds,
                  "host": outcome.host, "result": outcome.result}
        write_atomic(self._path(job), json.dumps(record, indent=1) + "\n")
        self._path(job, ".failed.json").unlink(missing_ok=True)
        return record

    def save_failure(self, job: Job, outcome: Outcome, attempts: int) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        record = {"format": RESULT_FORMAT, "job": job.spec(), "attempts": attempts, "error": outcome.error,
                  "traceback": outcome.trace, "host": outcome.host}
        write_atomic(self._path(job, ".failed.json"), json.dumps(record, indent=1) + "\n")


def _well_formed(job: Job, result: dict[str, Any]) -> bool:
    """A built-in task's saved result has what the figures read (an edited or truncated one is run again)."""
    from normsim.experiments.tasks import RESULT_CHECKS

    check = RESULT_CHECKS.get(job.task)
    return check is None or bool(check(result))


@dataclass
class SweepResult:
    results: dict[str, dict[str, Any]]  # job id -> the task's result
    failed: dict[str, str]  # job id -> its last error
    ran: list[str]  # ids run by this call (resumed ones are not)
    resumed: list[str]
    not_run: list[str]  # after a failure in their chain

    def of(self, job: Job) -> dict[str, Any] | None:
        return self.results.get(job.id)


def run_sweep(chains: Sequence[Sequence[Job]], out: str | Path, executor: Executor, *, resume: bool = False,
              retries: int = 2, progress: bool = True, desc: str = "sweep") -> SweepResult:
    """Run every chain's jobs (see the module docstring); returns what is known of each job."""
    if retries < 0:
        raise NormsimError(f"retries must be >= 0, got {retries}", field="--retries")
    out = Path(out).resolve()  # workers elsewhere see the same absolute paths (a shared filesystem)
    for folder in (out, out / "jobs", out / "runs"):
        if folder.exists() and not folder.is_dir():
            raise NormsimError("is a file; the sweep needs a folder here", file=str(folder), field="--out")
    lock = folder_lock(out)  # one sweep per folder
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock.__enter__()
    except (FileRefused, OSError) as error:
        executor.close()
        message = str(error) if isinstance(error, FileRefused) else f"cannot write here: {error.strerror or error}"
        raise NormsimError(message, file=str(out), field="--out") from None
    try:
        return _run_sweep(chains, out, executor, resume=resume, retries=retries, progress=progress, desc=desc)
    finally:
        lock.__exit__(None, None, None)


def _run_sweep(chains: Sequence[Sequence[Job]], out: Path, executor: Executor, *, resume: bool, retries: int,
               progress: bool, desc: str) -> SweepResult:
    store = ResultStore(out / "jobs")
    jobs = [job for chain in chains for job in chain]
    if len({job.id for job in jobs}) != len(jobs):
        raise NormsimError("the sweep lists a job twice", field="jobs")
    if not resume and store.saved():
        raise NormsimError(f"{len(store.saved())} results of an earlier sweep are here: add --resume to keep them "
                           f"and run only the missing jobs, or choose another --out", file=str(store.folder),
                           field="--resume")
    result = SweepResult({}, {}, [], [], [])
    ready: deque[tuple[int, int]] = deque()  # (chain, position) of jobs that may start now
    total = len(jobs)
    for c, chain in enumerate(chains):
        position = 0
        while position < len(chain) and (record := store.load(chain[position])) is not None:
            result.results[chain[position].id] = record["result"]
            result.resumed.append(chain[position].id)
            position += 1
            if record["result"].get("stop"):
                total -= len(chain) - position
                position = len(chain)
        if position < len(chain):
            ready.append((c, position))
    attempts: dict[str, int] = {}
    bar = progress_bar(total=total, initial=len(result.resumed), desc=f"{desc} [{executor.name}]", unit="job",
                       disable=not progress, dynamic_ncols=True)
    running: dict[str, tuple[int, int]] = {}

    def show() -> None:
        bar.set_postfix(running=len(running), failed=len(result.failed), queued=len(ready))

    try:
        while ready or running:
            while ready and len(running) < executor.slots:
                c, p = ready.popleft()
                job = chains[c][p]
                attempts[job.id] = attempts.get(job.id, 0) + 1
                running[job.id] = (c, p)
                executor.submit(job, str(out / "runs" / job.id))
            show()
            job, outcome = executor.next_done()
            c, p = running.pop(job.id)
            chain = chains[c]
            if outcome.error is not None:
                if attempts[job.id] <= retries:
                    ready.appendleft((c, p))
                    bar.write(f"{job.id}: attempt {attempts[job.id]} failed ({outcome.error}); retrying")
                    continue
                store.save_failure(job, outcome, attempts[job.id])
                result.failed[job.id] = outcome.error
                result.not_run.extend(j.id for j in chain[p + 1:])
                bar.write(f"{job.id}: failed after {attempts[job.id]} attempts: {outcome.error}")
                bar.total -= len(chain) - p - 1
                bar.update(1)
                continue
            store.save(job, outcome, attempts[job.id])
            result.results[job.id] = outcome.result
            result.ran.append(job.id)
            bar.update(1)
            if outcome.result.get("stop"):
                bar.total -= len(chain) - p - 1
            elif p + 1 < len(chain):
                ready.appendleft((c, p + 1))
        show()
    except KeyboardInterrupt:
        bar.write(f"interrupted: {len(result.results)} of {bar.total} job results are in {store.folder} "
                  f"(add --resume to run the rest)")
        _write_summary(out, chains, result, executor.name, interrupted=running)
        raise
    finally:
        bar.close()
        executor.close()
    _write_summary(out, chains, result, executor.name)
    return result


@dataclass(frozen=True)
class SweepOptions:
    """How to run a sweep (the CLI's ``--executor --address --resume --retries``)."""

    executor: str = "serial"
    address: str | None = None
    resume: bool = False
    retries: int = 2
    progress: bool = True


def sweep(chains: Sequence[Sequence[Job]], out: str | Path, options: SweepOptions = SweepOptions(),
          desc: str = "sweep") -> SweepResult:
    """``run_sweep`` on the executor ``options`` name."""
    return run_sweep(chains, out, make_executor(options.executor, options.address), resume=options.resume,
                     retries=options.retries, progress=options.progress, desc=desc)


def _write_summary(out: Path, chains: Sequence[Sequence[Job]], result: SweepResult, executor: str,
                   interrupted: Iterable[str] = ()) -> None:
    """``OUT/sweep.json``: every job with its status, for people and for scripts."""
    status = {**{i: "interrupted" for i in interrupted},
              **{i: "resumed" for i in result.resumed}, **{i: "ran" for i in result.ran},
              **{i: "failed" for i in result.failed}, **{i: "not run (its chain failed)" for i in result.not_run}}
    rows = [{"id": job.id, "status": status.get(job.id, "not needed (its chain stopped)"),
             **{k: v for k, v in job.spec().items() if k != "settings"},
             **({"error": result.failed[job.id]} if job.id in result.failed else {})}
            for chain in chains for job in chain]
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "sweep.json", json.dumps({"executor": executor, "jobs": rows}, indent=1) + "\n")


def require_complete(result: SweepResult, out: str | Path) -> None:
    """A figure needs all its jobs: a clear error naming what failed (the rest is saved)."""
    if result.failed:
        first, error = next(iter(result.failed.items()))
        raise NormsimError(f"{len(result.failed)} job(s) failed, e.g. {first}: {error}; the others are saved, "
                           f"fix the cause and add --resume to run only what is missing",
                           file=str(Path(out) / "jobs"), field="jobs")


def single_jobs(jobs: Iterable[Job]) -> list[tuple[Job, ...]]:
    """Chains of one job each: independent jobs."""
    return [(job,) for job in jobs]
