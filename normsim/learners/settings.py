"""A learner's settings (its ``--hp`` names): read from the class, so plug-ins describe themselves too.

The names, types and defaults are the keyword arguments of the learner's constructors (its own
and its bases'), as Python declares them; the meanings are the class's ``setting_help`` and the
bounds its ``setting_bounds`` (each merged over its bases). ``normsim learners NAME`` prints them;
``unknown_setting`` words a typo.
"""
from __future__ import annotations

import difflib
import inspect
from dataclasses import dataclass
from typing import Any

_NOT_SETTINGS = ("self", "problem", "seed")  # the seed is --seed, the problem the scenario


@dataclass(frozen=True)
class Setting:
    name: str
    type: str  # as annotated (``float``, ``tuple[int, ...]``, ``int | None``); else the default's type
    default: Any
    meaning: str
    bound: str = ""  # e.g. "> 0" (the class's setting_bounds); "" none declared


def learner_settings(cls: type) -> list[Setting]:
    """Every setting of ``cls``: the class's own first, then those its bases add."""
    help_texts, bounds = _merged(cls, "setting_help"), _merged(cls, "setting_bounds")
    found: dict[str, Setting] = {}
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None or klass is object:
            continue
        for parameter in inspect.signature(init).parameters.values():
            if parameter.default is inspect.Parameter.empty or parameter.name in _NOT_SETTINGS or parameter.name in found:
                continue
            annotation = parameter.annotation
            kind = (annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))) \
                if annotation is not inspect.Parameter.empty else type(parameter.default).__name__
            found[parameter.name] = Setting(parameter.name, kind, parameter.default, help_texts.get(parameter.name, ""),
                                            bounds.get(parameter.name, ""))
    return list(found.values())


def _merged(cls: type, table: str) -> dict[str, str]:
    """The class attribute ``table`` (a dict) of ``cls`` merged over its bases' (the subclass wins)."""
    merged: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        merged.update(getattr(klass, "__dict__", {}).get(table, {}))
    return merged


def unknown_setting(cls: type, names: Any) -> str | None:
    """``unknown setting 'batchsize' (did you mean 'batch_size'?); settings: ...`` for the first unknown name, or None."""
    valid = [s.name for s in learner_settings(cls)]
    for name in names:
        if name not in valid:
            close = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
            guess = f" (did you mean '{close[0]}'?)" if close else ""
            listed = ", ".join(valid) if valid else "none"
            return f"unknown setting '{name}'{guess}; its settings: {listed} (see `normsim learners {cls.name}`)"
    return None


def format_default(value: Any) -> str:
    """As one would type it after ``--hp NAME=`` (YAML): ``null``, ``true``, ``[16, 20, 10]``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(format_default(v) for v in value) + "]"
    return str(value)


def settings_table(cls: type) -> list[str]:
    """The lines of ``normsim learners NAME``: each setting's name, type, default and meaning."""
    rows = [(s.name, f"{s.type} {s.bound}".strip(), format_default(s.default), s.meaning) for s in learner_settings(cls)]
    if not rows:
        return [f"{cls.name}: no settings"]
    widths = [max(len(row[i]) for row in rows + [("setting", "type", "default", "")]) for i in range(3)]
    head = ("setting", "type", "default", "meaning")
    lines = [f"{cls.name}: {cls.description}", "  ".join(h.ljust(w) for h, w in zip(head[:3], widths)) + "  " + head[3]]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row[:3], widths)) + "  " + row[3] for row in rows]
    lines.append(f"set with --hp NAME=VALUE (a YAML value), e.g. --hp {rows[0][0]}={rows[0][2]}")
    return lines
