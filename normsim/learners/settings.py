"""A learner's settings (its ``--hp`` names): read from the class, so plug-ins describe themselves too.

The names, types and defaults are the keyword arguments of the learner's constructors (its own
and its bases'), as Python declares them; the meanings and bounds are what the class documents, in a
``Settings:`` section of its docstring (one line a setting, ``name (bound): meaning``, the bound
optional, a longer meaning continued on deeper-indented lines) or in ``setting_help`` /
``setting_bounds`` dicts; each is merged over the bases, a subclass's word winning.
``normsim learners NAME`` prints them; ``unknown_setting`` words a typo.
"""
from __future__ import annotations

import difflib
import inspect
import re
from dataclasses import dataclass
from typing import Any

_NOT_SETTINGS = ("self", "problem", "seed")  # the seed is --seed, the problem the scenario


@dataclass(frozen=True)
class Setting:
    name: str
    type: str  # as annotated (``float``, ``tuple[int, ...]``, ``int | None``); else the default's type
    default: Any
    meaning: str
    bound: str = ""  # e.g. "> 0" (as the class documents it); "" none declared


def learner_settings(cls: type) -> list[Setting]:
    """Every setting of ``cls``: the class's own first, then those its bases add."""
    help_texts, bounds = declared(cls, "setting_help"), declared(cls, "setting_bounds")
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


def declared(cls: type, table: str) -> dict[str, str]:
    """Each class's documented ``table`` ("setting_help" or "setting_bounds": its docstring's section, then
    the dict of that name, which wins within a class) merged over its bases' (the subclass wins; a subclass that
    documents a setting without a bound keeps its base's bound)."""
    merged: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        own = vars(klass)
        documented = documented_settings(own.get("__doc__"))
        merged.update({name: entry[table == "setting_bounds"] for name, entry in documented.items()
                       if table == "setting_help" or entry[1]})
        merged.update(own.get(table, {}))
    return merged


_ENTRY = re.compile(r"(?P<name>[A-Za-z_]\w*)(?:\s*\((?P<bound>[^)]*)\))?:\s*(?P<meaning>.*)")
# A bound: an operator and a number (``> 0``, ``>= 1``, ``< 1e-3``), checked by training.hyperparameters.
BOUND = re.compile(r"(>=|<=|>|<)\s*(-?[0-9.]+(?:[eE]-?[0-9]+)?)")


def documented_settings(doc: str | None) -> dict[str, tuple[str, str]]:
    """``{name: (meaning, bound)}`` from the ``Settings:`` section of a docstring (empty without one).

    The section runs to the first line indented no deeper than its header; blank lines inside it are skipped.
    A line that is no ``name (bound): meaning`` (or a meaning's continuation), a bound that is no operator and
    number, and a name said twice are refused (ValueError), never skipped.
    """
    lines = inspect.cleandoc(doc or "").splitlines()
    stripped = [line.strip() for line in lines]
    if "Settings:" not in stripped:
        return {}
    start = stripped.index("Settings:")
    header_indent = len(lines[start]) - len(lines[start].lstrip())
    found: dict[str, tuple[str, str]] = {}
    entry_indent, name = None, None
    for line in lines[start + 1:]:
        indent = len(line) - len(line.lstrip())
        if not line.strip():
            continue
        if indent <= header_indent:
            break
        entry = _ENTRY.fullmatch(line.strip())
        if entry and (entry_indent is None or indent == entry_indent):
            entry_indent, name, bound = indent, entry["name"], (entry["bound"] or "").strip()
            if name in found:
                raise ValueError(f"setting {name!r} is documented twice in Settings:")
            if bound and not BOUND.fullmatch(bound):
                raise ValueError(f"setting {name!r}: a bound is an operator (>, >=, <, <=) and a number, got {bound!r}")
            found[name] = (entry["meaning"].strip(), bound)
        elif name is not None and indent > (entry_indent or 0):  # a meaning continued
            meaning, bound = found[name]
            found[name] = (f"{meaning} {line.strip()}", bound)
        else:
            raise ValueError(f"a Settings: line must read 'name (bound): meaning', got {line.strip()[:60]!r}")
    return found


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
