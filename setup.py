"""Build hook: ship the repository's ``conf/`` inside the wheel as the package ``ddism_lab.conf``.

``conf/`` at the top of the repository stays the single place a user edits; at build time it is
copied into ``<build>/ddism_lab/conf`` (plus an ``__init__.py`` so that Hydra's ``pkg://`` source
accepts it), so ``pip install .`` (a wheel) carries the config tree. In a checkout or an editable
install the CLI reads ``conf/`` itself (:data:`ddism_lab.config.CONF_DIR`).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


class build_py_with_conf(build_py):  # noqa: N801 - setuptools command naming
    """``build_py`` plus the copy of ``conf/*.yaml`` into ``ddism_lab/conf``."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):  # editable: the CLI reads conf/ in place
            return
        src = HERE / "conf"
        dst = Path(self.build_lib) / "ddism_lab" / "conf"
        if dst.exists():
            shutil.rmtree(dst)
        for path in sorted(src.rglob("*.yaml")):
            target = dst / path.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, target)
        (dst / "__init__.py").write_text('"""The config tree (copied from conf/ at build time)."""\n')


setup(cmdclass={"build_py": build_py_with_conf})
