"""The layering of the package (README, Development): nothing low imports anything high.

* ``flexilc.core`` (the general method) imports nothing of flexilc outside itself;
* ``flexilc.cases.awe`` (a plug-in) reaches flexilc only through public names of
  ``flexilc.core`` (its ``__all__``, or the ``__all__`` of a core module such as ``kernels``).
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import flexilc

PACKAGE = Path(flexilc.__file__).parent


def _imports(path: Path):
    """(module, level, names) of every import statement in a source file."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            yield node.module or "", node.level, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, 0, []


@pytest.mark.parametrize("path", sorted((PACKAGE / "core").glob("*.py")), ids=lambda p: p.name)
def test_core_imports_nothing_of_flexilc_outside_core(path):
    for module, level, _ in _imports(path):
        assert not (level == 0 and module.split(".")[0] == "flexilc"), (path.name, module)
        assert level <= 1, (path.name, module, level)  # ``from ..x`` would leave core


@pytest.mark.parametrize("path", sorted((PACKAGE / "cases" / "awe").glob("*.py")),
                         ids=lambda p: p.name)
def test_awe_case_uses_only_the_public_core_api(path):
    for module, level, names in _imports(path):
        assert level <= 1, (path.name, module, level)  # relative imports stay inside awe
        if level == 0 and module.split(".")[0] == "flexilc":
            assert module == "flexilc.core" or module.startswith("flexilc.core."), module
            public = importlib.import_module(module).__all__
            for name in names:
                assert not name.startswith("_") and name in public, (path.name, module, name)
