"""The learner interface every IRL method implements, and the registry that finds them.

A learner is built from a ``LearningProblem`` (never from a world's simulation), is given
its demonstrations once by ``setup``, and is trained by repeated ``train_step`` calls. Its
``state_dict`` holds everything needed for an exact resume.

Registry: built-ins are the concrete ``Learner`` subclasses defined in the modules of the
``normsim.learners`` package (so an in-tree baseline needs no install step); installed
packages add more through the entry-point group ``normsim.learners`` (``name =
"module:Class"``). A built-in name wins over an entry point of the same name.
"""
from __future__ import annotations

import abc
import importlib
import inspect
import pkgutil
import warnings
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import numpy as np

from normsim.core import plugins
from normsim.core.demonstrations import Demonstrations, demonstration_problems
from normsim.core.problem import LearningProblem
from normsim.learners.state import check_hyperparameters

ENTRY_POINT_GROUP = plugins.LEARNERS


class Learner(abc.ABC):
    """One IRL method. Subclasses set ``name``, say what they are in their docstring's first paragraph (or
    ``description``) and take their hyperparameters as keyword arguments (an unknown one is a
    ``TypeError``), each documented in the docstring's ``Settings:`` section (normsim.learners.settings)."""

    name: ClassVar[str]
    description: ClassVar[str]  # shown by `normsim learners`: the docstring's first paragraph, unless set
    state_format: ClassVar[str] = ""  # the checkpoint envelope's name, e.g. "normsim.cnirl" (see envelope())
    state_version: ClassVar[int] = 1
    # What each constructor keyword means, and the numeric ones' bounds (``"> 0"``: an operator and a number,
    # checked before the learner is built), for `normsim learners NAME` (names, types and defaults come from
    # the signature): the docstring's ``Settings:`` section says both; these dicts say the same where a
    # docstring cannot. Subclasses add theirs, merged over the bases (normsim.learners.settings).
    setting_help: ClassVar[dict[str, str]] = {}
    setting_bounds: ClassVar[dict[str, str]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        from normsim.learners.settings import documented_settings

        super().__init_subclass__(**kwargs)
        if "description" not in vars(cls) and cls.__doc__ and cls.__doc__.strip():
            cls.description = " ".join(inspect.cleandoc(cls.__doc__).split("\n\n")[0].split())
        try:  # a malformed Settings: section is said where the class is defined, not when it is trained
            documented_settings(vars(cls).get("__doc__"))
        except ValueError as error:
            raise ValueError(f"{cls.__module__}.{cls.__name__}'s docstring: {error}") from None

    @classmethod
    def settings(cls) -> list:
        """This learner's settings (``--hp`` names) with type, default and meaning."""
        from normsim.learners.settings import learner_settings

        return learner_settings(cls)

    def __init__(self, problem: LearningProblem, *, seed: int = 0, **hyperparameters: Any) -> None:
        self.problem = problem
        self.seed = int(seed)
        self.hyperparameters: dict[str, Any] = dict(hyperparameters)
        self.iteration = 0  # train_step calls so far

    @abc.abstractmethod
    def setup(self, demos: Demonstrations) -> None:
        """Take the training demonstrations (pre-index them as tensors)."""

    @abc.abstractmethod
    def train_step(self) -> dict[str, float]:
        """One training iteration; returns at least ``{"log_likelihood": mean per-step log-likelihood}``."""

    @abc.abstractmethod
    def action_probabilities(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        """``[B, A]`` float64: rows sum to 1, exactly 0 on invalid actions."""

    def act(self, states: np.ndarray, contexts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``[B]`` int64 actions sampled from ``action_probabilities`` (one uniform draw per row)."""
        p = self.action_probabilities(states, contexts)
        cdf = np.cumsum(p, axis=1)
        u = rng.random((p.shape[0], 1)) * cdf[:, -1:]
        a = (cdf <= u).sum(1)
        # Round-off can land past the last positive entry; fall back to the most likely action.
        a = np.minimum(a, p.shape[1] - 1)
        return np.where(p[np.arange(len(a)), a] > 0, a, p.argmax(1)).astype(np.int64)

    @abc.abstractmethod
    def state_dict(self) -> dict:
        """Everything needed for an exact resume: parameters, optimiser, RNG, iteration."""

    @abc.abstractmethod
    def load_state_dict(self, state: dict) -> None:
        """Restore what ``state_dict`` returned (on a learner built with the same problem and hyperparameters)."""

    def envelope(self) -> dict:
        """The part of every checkpoint that says what it is and where the run stood; ``state_dict`` adds its tensors."""
        return {"format": self.state_format, "version": self.state_version, "learner": self.name,
                "hyperparameters": {k: list(v) if isinstance(v, tuple) else v for k, v in self.hyperparameters.items()},
                "seed": self.seed, "iteration": self.iteration}

    def open_envelope(self, state: dict, saved_defaults: dict | None = None) -> None:
        """Refuse a state of another learner, version or settings (``ValueError``), then restore seed and iteration.

        ``saved_defaults``: settings that older checkpoints did not record, at the value they then had."""
        if state.get("format") != self.state_format or state.get("version") != self.state_version:
            raise ValueError(f"not a {self.state_format} v{self.state_version} state "
                             f"(format={state.get('format')!r}, version={state.get('version')!r})")
        check_hyperparameters({**(saved_defaults or {}), **state["hyperparameters"]}, self.hyperparameters)
        self.seed, self.iteration = int(state["seed"]), int(state["iteration"])

    def rewards(self) -> np.ndarray:
        """``[K + 1, S]`` learned reward maps (for pictures)."""
        raise NotImplementedError(f"{type(self).__name__} has no per-norm reward maps")

    def activations(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        """``[B, K + 1]`` activation weights of the reward functions (rows in the simplex)."""
        raise NotImplementedError(f"{type(self).__name__} has no norm activations")


def demonstration_arrays(problem: LearningProblem, demos: Demonstrations) -> tuple[np.ndarray, np.ndarray]:
    """The demonstrations' states and actions as int64, checked against the problem (``ValueError`` if unusable)."""
    problems = demonstration_problems(demos, problem)
    if problems:
        raise ValueError(problems[0][1])
    return np.asarray(demos.states, dtype=np.int64), np.asarray(demos.actions, dtype=np.int64)


# --- registry ---------------------------------------------------------------------------


def _builtin_learners() -> dict[str, type[Learner]]:
    """Concrete Learner subclasses with a ``name``, from every module of this package."""
    package = importlib.import_module("normsim.learners")
    found: dict[str, type[Learner]] = {}
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        if info.name.startswith("_") or info.name == "base":
            continue
        try:
            module = importlib.import_module(f"normsim.learners.{info.name}")
        except Exception as err:  # a broken module must not hide the others
            warnings.warn(f"normsim.learners.{info.name} failed to import: {err}", RuntimeWarning, stacklevel=3)
            continue
        for obj in vars(module).values():
            if (inspect.isclass(obj) and issubclass(obj, Learner) and not inspect.isabstract(obj)
                    and obj.__module__ == module.__name__ and isinstance(getattr(obj, "name", None), str)):
                found.setdefault(obj.name, obj)
    return found


def _entry_point_learners() -> dict[str, type[Learner]]:
    found: dict[str, type[Learner]] = {}
    for ep in plugins.installed(ENTRY_POINT_GROUP).values():
        try:
            cls = ep.load()
        except Exception as err:
            warnings.warn(f"learner entry point {ep.name!r} ({ep.value}) failed to load: {err}", RuntimeWarning, stacklevel=3)
            continue
        if not (inspect.isclass(cls) and issubclass(cls, Learner)):
            warnings.warn(f"learner entry point {ep.name!r} ({ep.value}) is not a Learner subclass", RuntimeWarning, stacklevel=3)
            continue
        found[ep.name] = cls
    return found


def available_learners() -> dict[str, type[Learner]]:
    """Every learner by name, sorted: built-ins merged with the ``normsim.learners`` entry points."""
    learners = _builtin_learners()
    for name, cls in _entry_point_learners().items():
        if name in learners and learners[name] is not cls:
            warnings.warn(f"learner entry point {name!r} is shadowed by the built-in {learners[name].__module__}."
                          f"{learners[name].__qualname__}", RuntimeWarning, stacklevel=2)
            continue
        learners.setdefault(name, cls)
    return dict(sorted(learners.items()))


def get_learner(name: str) -> type[Learner]:
    """The learner class called ``name``; ``ValueError`` listing the known names otherwise."""
    learners = available_learners()
    try:
        return learners[name]
    except KeyError:
        raise ValueError(f"unknown learner {name!r}; available: {', '.join(learners) or '(none)'}") from None


class _Registry(Mapping[str, type[Learner]]):
    """``LEARNERS[name]``: a live read-only view of ``available_learners()``."""

    def __getitem__(self, name: str) -> type[Learner]:
        return available_learners()[name]  # KeyError, as a Mapping should; get_learner() explains

    def __iter__(self) -> Iterator[str]:
        return iter(available_learners())

    def __len__(self) -> int:
        return len(available_learners())

    def __repr__(self) -> str:
        return f"LEARNERS({', '.join(self)})"


LEARNERS: Mapping[str, type[Learner]] = _Registry()
