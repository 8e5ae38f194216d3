"""The layering of the package (README, Development): nothing low imports anything high.

* ``flexilc.core`` (the general method) imports nothing of flexilc outside itself;
* ``flexilc.cases.awe`` (a plug-in) reaches flexilc only through public names of
  ``flexilc.core`` (its ``__all__``, or the ``__all__`` of a core module such as ``kernels``).

Static checks: an import through ``importlib`` at run time is not seen.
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


def _root_name(node):
    while isinstance(node, ast.Attribute):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


@pytest.mark.parametrize("path", sorted((PACKAGE / "cases" / "awe").glob("*.py")),
                         ids=lambda p: p.name)
def test_awe_case_reaches_no_private_name_through_a_module_import(path):
    # ``import flexilc.core.lifting as L`` then ``L._adjoint`` would pass the test above
    tree = ast.parse(path.read_text())
    bound = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "flexilc":
                    assert alias.name == "flexilc.core" or alias.name.startswith(
                        "flexilc.core."), (path.name, alias.name)
                    bound.add(alias.asname or alias.name.split(".")[0])
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                and not node.attr.startswith("__") and _root_name(node) in bound):
            raise AssertionError(f"{path.name}: private {node.attr} reached through a module")


def test_the_private_name_check_sees_an_aliased_module(tmp_path):
    source = tmp_path / "plugin.py"
    source.write_text("import flexilc.core.lifting as L\n\nL._adjoint\n")
    with pytest.raises(AssertionError, match="private _adjoint"):
        test_awe_case_reaches_no_private_name_through_a_module_import(source)
