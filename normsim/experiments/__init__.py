"""The paper's figures as functions of an output folder: ``FIGURES[name](out, quick=...)``."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from normsim.experiments import fig4, fig5, fig6, fig7

FIGURES: dict[str, Callable[..., list[Path]]] = {"fig4": fig4.run, "fig5": fig5.run, "fig6": fig6.run, "fig7": fig7.run}
