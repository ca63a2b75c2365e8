"""What every ``normsim`` command shares: the scenario arguments, checked numbers and paths, printing.

Both ``normsim.cli`` and the commands that live beside their library code (``normsim.export``)
import this module; it imports neither.
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import Any

from normsim.errors import NormsimError
from normsim.files import FileRefused, check_output_file, check_output_folder, holds_model

SEED_LIMIT = 2**63  # seeds are numpy int64 and torch seeds: [0, 2**63)
MAX_CELLS_X_OBJECTS = 1_000_000  # grid cells x objects: beyond this a world takes minutes or memory it cannot have
MAX_STEPS = 10_000_000  # episodes x horizon of one command: beyond this it runs for hours or writes gigabytes


def seed(text: str) -> int:
    """An argparse type: an integer in [0, 2**63)."""
    value = _integer(text)
    if not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"a seed must be in [0, 2**63), got {text[:40]}")
    return value


def count(least: int):
    """An argparse type: an integer >= ``least`` (episodes, iterations, objects)."""
    def parse(text: str) -> int:
        value = _integer(text)
        if value < least:
            raise argparse.ArgumentTypeError(f"must be an integer >= {least}, got {text[:40]}")
        return value

    parse.__name__ = f"integer >= {least}"
    return parse


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text[:40]!r}") from None


def scenario_args(p: argparse.ArgumentParser) -> None:
    from normsim.ontology.scenarios import known_scenarios

    names = ", ".join(known_scenarios()) or "none found here"
    p.add_argument("scenario", help=f"a scenario name ({names}) or a scenario file's path")
    p.add_argument("--objects", type=count(1), help="the scenario's number of objects (its file's `objects:`, "
                                                     "e.g. guests or patients); default: the file's")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value, e.g. gamma=0.9")


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    values: dict[str, Any] = {}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise NormsimError(f"expected KEY=VALUE, got {item[:120]!r}", file="<override>", field="--set")
        values[key.strip()] = value
    if args.objects is not None:
        values["objects"] = args.objects
    return values


def world(args: argparse.Namespace):
    """The world the scenario arguments describe, refused up front when it is too big to build or
    its expert's planning would overflow."""
    from normsim.ontology import load_scenario
    from normsim.planning import check_planning_scale
    from normsim.worlds import make_world

    scenario = load_scenario(args.scenario, overrides(args) or None)
    _check_steps(args, scenario.horizon)
    _check_outputs_are_no_inputs(args, scenario)
    cells = scenario.grid.width * scenario.grid.height
    if cells * scenario.objects > MAX_CELLS_X_OBJECTS:
        raise NormsimError(f"{scenario.grid.width} x {scenario.grid.height} cells x {scenario.objects} objects is more "
                           f"than the {MAX_CELLS_X_OBJECTS:,} this tool builds", field="grid")
    sanctions = [abs(norm.sanction) for norm in scenario.load_norms().norms]
    domain = scenario.domain.reward
    weights = list(domain.values()) if isinstance(domain, dict) else [domain]
    for role, beta, largest in (("expert", scenario.expert_beta, max(sanctions + [abs(w) for w in weights])),
                                ("learner", scenario.beta, 1.0)):
        problem = check_planning_scale(largest, scenario.gamma, beta)
        if problem:
            raise NormsimError(f"the {role}'s planning would overflow: {problem}",
                               field="expert_beta" if role == "expert" else "beta")
    return make_world(scenario)


def _check_steps(args: argparse.Namespace, horizon: int) -> None:
    """A command's episodes x horizon within MAX_STEPS (``--episodes``, and ``--eval-episodes`` when it evaluates)."""
    for name in ("episodes", "eval_episodes"):
        episodes = getattr(args, name, None)
        if name == "eval_episodes" and not getattr(args, "eval_every", 0):
            continue
        if isinstance(episodes, int) and episodes * horizon > MAX_STEPS:
            raise NormsimError(f"{episodes:,} episodes x horizon {horizon:,} = {episodes * horizon:,} steps, more than the "
                               f"{MAX_STEPS:,} steps one command runs", field="--" + name.replace("_", "-"))


def _check_outputs_are_no_inputs(args: argparse.Namespace, scenario) -> None:
    """No output file of the command is one of its inputs (the scenario, its norm file)."""
    inputs = [p for p in (scenario.source_path, scenario.norms_path) if p is not None]
    for flag in ("out", "render"):
        path = getattr(args, flag, None)
        if not isinstance(path, str) or Path(path).is_dir():
            continue
        for given in inputs:
            if _same_file(Path(path), given):
                raise NormsimError(f"is an input of this command ({given}): writing it would destroy what the command "
                                   f"reads", file=path, field=f"--{flag}")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def output_file(path: str, flag: str = "--out", overwrite: bool = False, suffix: str | None = None) -> Path:
    """An output file's absolute path, checked before any work; an existing file is replaced only with ``--overwrite``.

    A file inside a model folder (``files.holds_model``) is refused: only the run that owns the folder writes
    there. ``suffix`` (``.gif``): the format the file is written in, which its name must say.
    """
    try:
        target = check_output_file(path)
    except FileRefused as error:
        raise NormsimError(str(error), file=path, field=flag) from None
    if suffix is not None and target.suffix.lower() != suffix:
        raise NormsimError(f"must end with {suffix} (it is written as {suffix[1:].upper()})", file=path, field=flag)
    if holds_model(target.parent):
        raise NormsimError(f"is inside the model folder {target.parent}, which only `normsim train` writes: "
                           f"choose a path outside it", file=path, field=flag)
    if target.exists() and not overwrite:
        raise NormsimError("exists; pass --overwrite to replace it", file=path, field=flag)
    return target


def output_folder(path: str, flag: str = "--out") -> Path:
    """An output folder's absolute path, checked before any work."""
    try:
        return check_output_folder(path)
    except FileRefused as error:
        raise NormsimError(str(error), file=path, field=flag) from None


HEADLINE_RATES = ("help_rate", "avoid_failure_rate")


def rate_names(metrics: dict[str, Any]) -> list[str]:
    """The rates of a result, headline first: help, avoid failure, then every other declared ``*_rate``."""
    others = [k for k in metrics if k.endswith("_rate") and not k.startswith("expert_") and k not in HEADLINE_RATES]
    return [*HEADLINE_RATES, *others]


def expert_part(result: dict[str, Any]) -> dict[str, Any]:
    """The ``expert_*`` rates of an evaluation, without their prefix."""
    return {k.removeprefix("expert_"): v for k, v in result.items() if k.startswith("expert_") and k.endswith("_rate")}


def print_rates(label: str, metrics: dict[str, Any]) -> None:
    """One line of rates: help and avoid-failure, then every other declared metric, each by its name."""
    fmt = lambda v: "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"  # noqa: E731
    parts = [f"{name.removesuffix('_rate').replace('_', '-')} {fmt(metrics.get(name))}" for name in rate_names(metrics)]
    print(f"{label:>10}: " + "  ".join(parts))


def print_meanings(world) -> None:
    """What each rate counts and which way is good, as the scenario file declares it."""
    from normsim.evaluation.metrics import describe

    for name, meaning in describe(world).items():  # labelled as the rate lines label them
        print(f"  {name.removesuffix('_rate').replace('_', '-')}: {meaning}")


def objects(world) -> str:
    """``2 guests``, ``5 supply_locations, 1 runner``."""
    return ", ".join(k.describe() for k in world.kinds.values())


def hyperparameters(items: list[str] | None) -> tuple[tuple[str, Any], ...]:
    """``--hp NAME=VALUE`` items as (name, value) pairs, each value read as YAML."""
    pairs = []
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise NormsimError(f"expected NAME=VALUE, got {item[:120]!r}", field="--hp")
        pairs.append((key.strip(), _hp_value(key.strip(), value)))
    return tuple(pairs)


def _hp_value(key: str, text: str) -> Any:
    """One ``--hp`` value as YAML, through the same safe loader (and limits) as every YAML file."""
    from normsim.ontology.yamlio import parse_yaml

    try:
        value = parse_yaml(text, file="<--hp>", empty_ok=True).data
    except NormsimError as error:
        raise NormsimError(f"{key}: not a YAML value ({error.message})", field="--hp") from None
    if isinstance(value, str):  # YAML 1.1 reads 1e-3 and nan as text; a number is meant
        try:
            return float(value)
        except ValueError:
            pass
    return value
