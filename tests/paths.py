"""The repository's root, the one place a test finds the shipped files from (tests live one folder
down or more, so ``Path(__file__).parents[...]`` would differ by file)."""
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
