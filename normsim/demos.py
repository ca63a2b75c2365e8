"""The demonstrations file format: write, read, validate, version (the data type is ``normsim.core.demonstrations``)."""
from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

from normsim.core.demonstrations import Demonstrations
from normsim.errors import DemonstrationsError
from normsim.files import FileRefused, check_regular, write_atomic


# --- the file format ------------------------------------------------------
# One .npz archive (numpy's zip of .npy arrays, no pickles):
#   format   "normsim.demonstrations"      version  FORMAT_VERSION
#   offsets  int64 [E + 1]                 states   int64 [T]
#   contexts float32 [T, C]                actions  int64 [T]
#   outcome.<name>  bool or number [E, N]  (what scores an episode, per entity)
#   scenario  the resolved scenario YAML   seed     int64
#   provenance  (version 2) JSON text: the world's shape and the digest of its scenario and norm files
# Version 1 files (no provenance) are still read; their shapes are checked, not their origin.
FORMAT = "normsim.demonstrations"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
# Checked on the zip's directory before anything is decompressed (a small file may unpack to gigabytes).
MAX_ARCHIVE_BYTES = 256 * 1024 * 1024  # uncompressed, all members together
MAX_MEMBERS = 256
MAX_PROVENANCE_CHARS = 10_000
_STEP_DTYPES = {"offsets": np.int64, "states": np.int64, "contexts": np.float32, "actions": np.int64}


def save_demonstrations(demos: Demonstrations, path: str | os.PathLike) -> Path:
    """Write atomically: a crash leaves the old file or the new one, never half of one."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "version": np.array(FORMAT_VERSION, np.int64),
        "scenario": np.array(demos.scenario),
        "seed": np.array(demos.seed, np.int64),
        "provenance": np.array(json.dumps(demos.provenance, sort_keys=True)),
        **{key: np.asarray(getattr(demos, key), dtype) for key, dtype in _STEP_DTYPES.items()},
        **{f"outcome.{key}": np.asarray(value) for key, value in sorted(demos.outcomes.items())},
    }
    try:
        write_atomic(path, lambda tmp: _savez(tmp, arrays))
    except OSError as error:  # an unwritable folder, a full disk, a folder by the file's name, ...
        raise DemonstrationsError(f"cannot write: {error.strerror or error}", file=str(path)) from None
    return path


def _savez(path: str, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as handle:  # a handle: numpy would append ".npz" to a bare name
        np.savez_compressed(handle, **arrays)


def _check_archive(path: Path) -> None:
    """The file is a regular file whose zip directory promises bounded sizes (before any unpacking)."""
    try:
        check_regular(path, MAX_ARCHIVE_BYTES)
    except FileRefused as error:
        raise DemonstrationsError(str(error), file=str(path)) from None
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.infolist()
    except (zipfile.BadZipFile, OSError, ValueError, NotImplementedError) as error:  # the last: a corrupt "zip version"
        raise DemonstrationsError(f"not a readable .npz archive ({type(error).__name__})", file=str(path)) from None
    if len(members) > MAX_MEMBERS:
        raise DemonstrationsError(f"{len(members)} members, more than the {MAX_MEMBERS} allowed", file=str(path))
    total = sum(member.file_size for member in members)
    if total > MAX_ARCHIVE_BYTES:
        raise DemonstrationsError(f"unpacks to {total} bytes, more than the {MAX_ARCHIVE_BYTES} allowed", file=str(path))


def load_demonstrations(path: str | os.PathLike) -> Demonstrations:
    """Read and check a demonstrations file; any problem is a DemonstrationsError naming the field."""
    path = Path(path)
    fail = lambda field, message: DemonstrationsError(message, file=str(path), field=field)  # noqa: E731
    _check_archive(path)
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
    version = arrays["version"]
    if version.shape != () or version.dtype.kind not in "iu" or int(version) not in READABLE_VERSIONS:
        raise fail("version", f"expected version {' or '.join(map(str, READABLE_VERSIONS))}, found {str(version)[:40]}")
    provenance = _provenance(arrays, int(version), fail)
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
    return Demonstrations(offsets, states, contexts, actions, outcomes, str(arrays["scenario"]), int(arrays["seed"]),
                          provenance)


def _provenance(arrays: dict[str, np.ndarray], version: int, fail) -> dict:
    if version < 2:
        return {}
    value = arrays.get("provenance")
    if value is None:
        raise fail("provenance", "missing")
    if value.shape != () or value.dtype.kind != "U" or len(str(value)) > MAX_PROVENANCE_CHARS:
        raise fail("provenance", f"must be JSON text of at most {MAX_PROVENANCE_CHARS} characters")
    try:
        provenance = json.loads(str(value))
    except ValueError:
        raise fail("provenance", "not JSON text") from None
    if not isinstance(provenance, dict):
        raise fail("provenance", "must be a JSON object")
    return provenance
