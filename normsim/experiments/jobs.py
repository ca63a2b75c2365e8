"""What a sweep is made of: the job, one attempt's outcome, the executor's interface.

The bottom layer of ``normsim.experiments``: ``tasks`` (what a job does), ``executors``
(where it runs) and ``sweep`` (the loop that saves results) all build on it, and it
imports none of them.
"""
from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping, Protocol

import numpy as np


@dataclass(frozen=True, eq=True)
class Job:
    task: str  # a name in tasks.TASKS, or "package.module:function"
    scenario: str
    learner: str
    objects: int
    seed: int = 0
    settings: Mapping[str, Any] = field(default_factory=dict)  # JSON-able; the task's knobs

    def spec(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self), sort_keys=True))

    @property
    def id(self) -> str:
        digest = hashlib.sha1(json.dumps(self.spec(), sort_keys=True).encode()).hexdigest()[:10]
        task, scenario, learner = (re.sub(r"[^A-Za-z0-9._-]+", "-", name)
                                   for name in (self.task, Path(self.scenario).stem, self.learner))
        return f"{task}_{scenario}_{learner}_n{self.objects}_s{self.seed}_{digest}"


@dataclass(frozen=True)
class Outcome:
    """What one attempt at a job gave: a result, or the error that stopped it."""

    result: dict[str, Any] | None = None
    error: str | None = None
    trace: str | None = None
    seconds: float = 0.0
    host: str = ""


class Executor(Protocol):
    name: str
    slots: int  # jobs it runs at once

    def submit(self, job: Job, workdir: str) -> None: ...

    def next_done(self) -> tuple[Job, Outcome]: ...

    def close(self) -> None: ...


def finite(x: Any) -> Any:
    """NaN and infinities as null (strict JSON; an undefined rate is null), recursively."""
    if isinstance(x, np.generic):  # numpy scalars, as tasks often return them
        x = x.item()
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite(v) for v in x]
    return x
