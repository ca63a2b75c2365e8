"""Demonstrations: flat arrays indexed by episode offsets, the data type every learner reads."""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from normsim.errors import DemonstrationsError


@dataclass(frozen=True)
class Demonstrations:
    """Steps of episode ``e`` are ``offsets[e]:offsets[e + 1]`` in every per-step array."""

    offsets: np.ndarray  # [E + 1] int64
    states: np.ndarray  # [T] int64, the robot's state index
    contexts: np.ndarray  # [T, C] float32, the humans' statuses the robot saw
    actions: np.ndarray  # [T] int64, the robot's action
    outcomes: dict[str, np.ndarray] = field(default_factory=dict)  # per-episode scores, [E, N]
    scenario: str = ""  # the resolved scenario, as YAML text
    seed: int = 0

    @property
    def n_episodes(self) -> int:
        return len(self.offsets) - 1

    @property
    def n_steps(self) -> int:
        return len(self.states)

    def episodes(self, index: np.ndarray | slice) -> "Demonstrations":
        """A subset of whole episodes, as a new Demonstrations."""
        chosen = np.arange(self.n_episodes)[index]
        steps = np.concatenate([np.arange(self.offsets[e], self.offsets[e + 1]) for e in chosen]) if len(chosen) else np.zeros(0, np.int64)
        lengths = self.offsets[chosen + 1] - self.offsets[chosen]
        return Demonstrations(
            offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            states=self.states[steps],
            contexts=self.contexts[steps],
            actions=self.actions[steps],
            outcomes={k: v[chosen] for k, v in self.outcomes.items()},
            scenario=self.scenario,
            seed=self.seed,
        )


# --- the file format ------------------------------------------------------
# One .npz archive (numpy's zip of .npy arrays, no pickles):
#   format   "normsim.demonstrations"      version  FORMAT_VERSION
#   offsets  int64 [E + 1]                 states   int64 [T]
#   contexts float32 [T, C]                actions  int64 [T]
#   outcome.<name>  bool or number [E, N]  (what scores an episode, per entity)
#   scenario  the resolved scenario YAML   seed     int64
FORMAT = "normsim.demonstrations"
FORMAT_VERSION = 1
_STEP_DTYPES = {"offsets": np.int64, "states": np.int64, "contexts": np.float32, "actions": np.int64}


def save_demonstrations(demos: Demonstrations, path: str | os.PathLike) -> Path:
    """Write atomically: a crash leaves the old file or the new one, never half of one."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "version": np.array(FORMAT_VERSION, np.int64),
        "scenario": np.array(demos.scenario),
        "seed": np.array(demos.seed, np.int64),
        **{key: np.asarray(getattr(demos, key), dtype) for key, dtype in _STEP_DTYPES.items()},
        **{f"outcome.{key}": np.asarray(value) for key, value in sorted(demos.outcomes.items())},
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as error:  # an unwritable folder, a file where the folder should be, ...
        raise DemonstrationsError(f"cannot write here: {error.strerror or error}", file=str(path)) from None
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    except BaseException as error:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(error, OSError):  # a full disk, a folder by the file's name, ...
            raise DemonstrationsError(f"cannot write: {error.strerror or error}", file=str(path)) from None
        raise
    return path


def load_demonstrations(path: str | os.PathLike) -> Demonstrations:
    """Read and check a demonstrations file; any problem is a DemonstrationsError naming the field."""
    path = Path(path)
    fail = lambda field, message: DemonstrationsError(message, file=str(path), field=field)  # noqa: E731
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except FileNotFoundError:
        raise fail(None, "no such file") from None
    except Exception as error:  # zipfile, ValueError, OSError: all mean "not a demonstrations file"
        first = next((line.strip() for line in str(error).splitlines() if line.strip()), "")  # one line per problem
        raise fail(None, f"not a readable .npz archive ({type(error).__name__}: {first[:300]})") from None
    for key in ("format", "version", "scenario", "seed", *_STEP_DTYPES):
        if key not in arrays:
            raise fail(key, "missing")
    for key, value in arrays.items():  # a member without the .npy header comes back as raw bytes
        if not isinstance(value, np.ndarray):
            raise fail(key, "not a .npy array")
    if arrays["format"].shape != () or str(arrays["format"]) != FORMAT:
        raise fail("format", f"expected {FORMAT!r}, found {arrays['format']!r}")
    if arrays["version"].shape != () or arrays["version"].dtype.kind not in "iu" or int(arrays["version"]) != FORMAT_VERSION:
        raise fail("version", f"expected version {FORMAT_VERSION}, found {arrays['version']!r}")
    for key, dtype in _STEP_DTYPES.items():
        if arrays[key].dtype != dtype:
            raise fail(key, f"dtype {arrays[key].dtype}, expected {np.dtype(dtype)}")
    offsets, states, contexts, actions = (arrays[k] for k in _STEP_DTYPES)
    steps = len(states) if states.ndim == 1 else -1
    if offsets.ndim != 1 or len(offsets) < 1 or offsets[0] != 0 or np.any(np.diff(offsets) < 0) or offsets[-1] != steps:
        raise fail("offsets", f"must rise from 0 to the number of steps ({steps}), shape {offsets.shape}")
    if states.ndim != 1 or (states < 0).any():
        raise fail("states", f"must be a 1-D array of state indices >= 0, shape {states.shape}")
    if actions.shape != states.shape or (actions < 0).any():
        raise fail("actions", f"must match states {states.shape} with indices >= 0, shape {actions.shape}")
    if contexts.ndim != 2 or len(contexts) != steps or not np.isfinite(contexts).all():
        raise fail("contexts", f"must be finite with shape [{steps}, C], shape {contexts.shape}")
    if arrays["seed"].shape != () or arrays["seed"].dtype.kind not in "iu":
        raise fail("seed", f"must be one integer, found {arrays['seed']!r}")
    if arrays["scenario"].shape != () or arrays["scenario"].dtype.kind != "U":
        raise fail("scenario", f"must be the scenario's YAML text, found {arrays['scenario'].dtype} {arrays['scenario'].shape}")
    episodes = len(offsets) - 1
    outcomes = {key.split(".", 1)[1]: value for key, value in arrays.items() if key.startswith("outcome.")}
    for key, value in outcomes.items():
        if value.ndim != 2 or len(value) != episodes:
            raise fail(f"outcome.{key}", f"must have shape [{episodes}, N], shape {value.shape}")
    return Demonstrations(offsets, states, contexts, actions, outcomes, str(arrays["scenario"]), int(arrays["seed"]))
