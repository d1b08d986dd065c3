"""The module names of before the subpackages, kept for one release.

``import uavrl.evaluate`` (or ``from uavrl.train import train``) still works: it warns
once with a :class:`DeprecationWarning` naming the new place and gives the module that
lives there (the same object, so patching either name patches both). The names go in
the release after 0.1. ``uavrl.transforms``, which the docs name as the public home of
the APF transforms, stays without a warning.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: Old module name -> where it lives now.
MOVED = {
    f"uavrl.{name}": f"uavrl.{package}.{name}"
    for package, names in {
        "records": ("checkpoint", "tracking"),
        "world": ("physics", "scenarios", "env", "apf", "geodesic", "transforms", "stack", "kernel", "gym"),
        "config": ("recipes", "provenance"),
        "pilots": ("planners", "experts", "yardsticks"),
        "evaluation": ("evaluate", "generalisation", "plots"),
        "learning": ("nets", "guidance", "selection", "train", "algos"),
        "reporting": ("report", "export"),
        "orchestration": ("workers", "study", "tune"),
    }.items()
    for name in names
}
#: Old names that are public API, kept without a warning.
PUBLIC = {"uavrl.transforms"}


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old name (or a module under it, ``uavrl.algos.sac``) and loads the new one."""

    @staticmethod
    def _target(name: str) -> str | None:
        if not name.startswith("uavrl."):
            return None
        for old, new in MOVED.items():
            if name == old or name.startswith(old + "."):
                return new + name[len(old):]
        return None

    def find_spec(self, fullname, path=None, target=None):
        new = self._target(fullname)
        return importlib.util.spec_from_loader(fullname, self) if new else None

    def create_module(self, spec):
        new = self._target(spec.name)
        if spec.name not in PUBLIC:
            warnings.warn(f"{spec.name} has moved to {new}; the old name goes in the next release",
                          DeprecationWarning, stacklevel=2)  # importlib's frames are skipped: the importer's line
        return importlib.import_module(new)

    def exec_module(self, module) -> None:  # the module is the new one, already executed
        pass


def install() -> None:
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        # First: an editable install's own finder would otherwise map an old name to a
        # stale file of that name.
        sys.meta_path.insert(0, _MovedFinder())
