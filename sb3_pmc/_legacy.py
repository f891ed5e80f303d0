"""Old import paths of modules that moved into subpackages, kept importable.

Model zips pickle the class paths they were saved with (``sb3_pmc.extractor.
FilterFeaturesExtractor`` in every zip saved before the move), and users' scripts import
``sb3_pmc.vec_env`` and the like; each old path is served by the module now at its new
place (the same module object, so classes and isinstance checks are shared).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys

#: old module path -> new module path
MOVED: dict[str, str] = {
    "sb3_pmc.vec_env": "sb3_pmc.common.vec_env",
    "sb3_pmc.extractor": "sb3_pmc.features.extractors",
    "sb3_pmc.single_agent": "sb3_pmc.evaluation.single_agent",
    "sb3_pmc.provenance": "sb3_pmc.common.provenance",
    "sb3_pmc.safe_load": "sb3_pmc.maddpg.safe_load",
    "sb3_pmc.cli": "sb3_pmc.common.cli",
    "sb3_pmc.diagnostics": "sb3_pmc.evaluation.diagnostics",
    "sb3_pmc.figures": "sb3_pmc.paper.figures",
    "sb3_pmc.table3_records": "sb3_pmc.paper.table3_records",
    "sb3_pmc.filter_fits": "sb3_pmc.paper.filter_fits",
    "sb3_pmc.filter_tables": "sb3_pmc.paper.filter_tables",
    "sb3_pmc.train_bench": "sb3_pmc.paper.train_bench",
    "sb3_pmc.thread_bench": "sb3_pmc.paper.thread_bench",
    "sb3_pmc.zoo.train": "sb3_pmc.zoo.experiment",
    # common/ holds only leaves: what built on the layers above it moved up
    "sb3_pmc.common.safe_load": "sb3_pmc.maddpg.safe_load",
    "sb3_pmc.common.extractors": "sb3_pmc.features.extractors",
    "sb3_pmc.common.evaluation": "sb3_pmc.evaluation.evaluation",
    "sb3_pmc.common.diagnostics": "sb3_pmc.evaluation.diagnostics",
    "sb3_pmc.common.diagnosis": "sb3_pmc.evaluation.diagnosis",
    "sb3_pmc.common.single_agent": "sb3_pmc.evaluation.single_agent",
    # the config schema's value rules, a stdlib-only leaf that filters/ and zoo/ share
    "sb3_pmc.zoo.schema": "sb3_pmc.common.schema",
}


class _Alias(importlib.abc.Loader):
    def __init__(self, target: str) -> None:
        self.target = target

    def create_module(self, spec):  # the moved module itself, not a copy
        module = importlib.import_module(self.target)
        self._spec = module.__spec__
        return module

    def exec_module(self, module) -> None:
        module.__spec__ = self._spec  # importlib set the alias's spec on it: keep the real one


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Alias(MOVED[fullname]))


def install() -> None:
    """Serve the old paths (once per process)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
