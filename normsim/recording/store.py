"""A demonstrations file that a person's episodes are appended to, one whole episode at a time.

Each append rewrites the file atomically (``save_demonstrations``: the old file or the new one,
never half of one), so a closed tab or a killed server loses at most the episode in progress.
One recorder at a time: ``FILE.lock`` is held with ``flock`` for as long as the store is open;
the kernel drops that lock when its process dies, so a killed server never leaves a stale one.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from normsim.demos import Demonstrations, load_demonstrations, save_demonstrations
from normsim.errors import NormsimError

MADE_BY = "human"

try:
    import fcntl
except ImportError:  # (Windows) no flock: one recorder per file is then up to the user
    fcntl = None


class RecordingError(NormsimError):
    """A demonstrations file that cannot be recorded into (held by another recorder, of another scenario, ...)."""


class EpisodeStore:
    """Open with ``open()`` (takes the lock, reads what the file holds), then ``append`` whole episodes."""

    def __init__(self, path: str | os.PathLike, world: Any, seed: int | None = None):
        self.path, self.world = Path(path), world
        self.lock_path = self.path.with_name(self.path.name + ".lock")
        self._requested_seed = seed
        self._fd: int | None = None
        self.demos: Demonstrations | None = None
        self.seed = 0 if seed is None else seed

    @property
    def episodes(self) -> int:
        return 0 if self.demos is None else self.demos.n_episodes

    def open(self) -> "EpisodeStore":
        self._lock()
        try:
            if self.path.exists():
                self.demos = self._existing()
                self.seed = self.demos.seed
        except BaseException:
            self.close()
            raise
        return self

    def _existing(self) -> Demonstrations:
        from normsim.provenance import scenario_digest, shape_mismatch

        demos = load_demonstrations(self.path)
        made_by = demos.provenance.get("made_by", "expert")
        if made_by != MADE_BY:
            raise RecordingError(f"holds demonstrations made by {made_by}: record people into a file of their own",
                                 file=str(self.path), field="--record")
        mismatch = shape_mismatch(demos.provenance, self.world)
        digest = scenario_digest(self.world.scenario)
        if mismatch or demos.provenance.get("scenario_digest") != digest:
            why = mismatch or f"other scenario settings or norm files (digest {demos.provenance.get('scenario_digest')}, this scenario's {digest})"
            raise RecordingError(f"holds episodes of {why}: record into another file", file=str(self.path), field="--record")
        if self._requested_seed is not None and self._requested_seed != demos.seed:
            raise RecordingError(f"was recorded with seed {demos.seed} (episode e plays the world of seed ({demos.seed}, e)); "
                                 f"leave --seed out to add to it, or record into another file", file=str(self.path), field="--seed")
        return demos

    def _lock(self) -> None:
        if fcntl is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 200).decode("utf-8", "replace").strip()
                os.close(fd)
                raise RecordingError(f"is being recorded into by another `normsim play` ({holder or 'a running process'}): "
                                     f"close that one first, or record into another file", file=str(self.path),
                                     field="--record") from None
            try:
                same = os.stat(self.lock_path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:  # (else its holder removed it while we opened it: try again)
                os.ftruncate(fd, 0)
                os.write(fd, json.dumps({"pid": os.getpid()}).encode())
                self._fd = fd
                return
            os.close(fd)
        raise RecordingError(f"could not take the lock {self.lock_path}", file=str(self.path), field="--record")

    def close(self) -> None:
        if self._fd is not None:
            self.lock_path.unlink(missing_ok=True)  # while held: a recorder that opened it meanwhile retries
            os.close(self._fd)
            self._fd = None

    def append(self, episode: Demonstrations) -> int:
        """Add one whole episode (a Demonstrations of one episode); returns the episodes the file now holds."""
        from normsim.provenance import demos_provenance

        old = self.demos
        parts = [episode] if old is None else [old, episode]
        lengths = np.concatenate([np.diff(p.offsets) for p in parts])
        merged = Demonstrations(
            offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            states=np.concatenate([p.states for p in parts]),
            contexts=np.concatenate([p.contexts for p in parts]),
            actions=np.concatenate([p.actions for p in parts]),
            outcomes={key: np.concatenate([p.outcomes[key] for p in parts]) for key in episode.outcomes
                      if all(key in p.outcomes for p in parts)},
            scenario=self.world.scenario.resolved_yaml(),
            seed=self.seed,
            provenance={**demos_provenance(self.world), "made_by": MADE_BY,
                        "seeds": "episode e's world is seeded by normsim.evaluation.rollout.episode_seed(seed, e)"},
        )
        save_demonstrations(merged, self.path)  # atomic
        self.demos = merged
        return merged.n_episodes
