"""Load a source tree's ``deepc_casadi`` under another module name, so that two or more
trees run in one process (the A/B scripts ``ab_trees.py`` and ``ab_phases.py``)."""

import importlib.util
import sys
from types import ModuleType


def load_tree(name: str, path: str) -> ModuleType:
    """The package ``deepc_casadi`` of the checkout at ``path``, imported as ``name``."""
    spec = importlib.util.spec_from_file_location(
        name,
        path + "/deepc_casadi/__init__.py",
        submodule_search_locations=[path + "/deepc_casadi"],
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
