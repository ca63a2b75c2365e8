"""The build step pyproject.toml cannot say: ship the repository's scenarios/ and norms/ inside the package.

The YAML files stay in one place in git (the top-level scenarios/ and norms/ folders, which the
scenario files' relative ``norms:`` paths point between); every wheel built from this tree copies
them to ``normsim/_data/scenarios`` and ``normsim/_data/norms``, where ``normsim.ontology.scenarios``
finds them with ``importlib.resources``. Everything else is in pyproject.toml.
"""
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
SHIPPED = ("scenarios", "norms")  # top-level folders -> normsim/_data/<folder>


class BuildWithData(build_py):
    """build_py, plus the shipped YAML under ``normsim/_data`` of the build (not of the source tree)."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):  # an editable install reads the source tree's folders directly
            return
        for folder in SHIPPED:
            for source in sorted((HERE / folder).glob("*.yaml")):
                target = Path(self.build_lib, "normsim", "_data", folder, source.name)
                self.mkpath(str(target.parent))
                self.copy_file(str(source), str(target))


setup(cmdclass={"build_py": BuildWithData})
