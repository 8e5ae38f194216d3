"""Every public function and class documents every argument (numpydoc), as STYLE.md asks.

The public API is what ``flexilc``, ``flexilc.core``, ``flexilc.cases.awe`` and each of their
modules export in ``__all__``, and the public methods of the classes among them. An argument
counts as documented when it is named on a ``name : type`` line (or ``a, b : type``) in a
``Parameters``, ``Other Parameters`` or ``Attributes`` section of the object's docstring (for
a class: its own or its ``__init__``'s).
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
import typing

import pytest

MODULES = ("flexilc", "flexilc.core", "flexilc.cases.awe")
SECTIONS = ("Parameters", "Other Parameters", "Attributes")


def _public_objects():
    """Everything in ``__all__`` of the public modules and of every module of flexilc.core
    and flexilc.cases.awe, and the public methods of the public classes."""
    modules = [importlib.import_module(m) for m in MODULES]
    for package in ("flexilc.core", "flexilc.cases.awe"):
        path = importlib.import_module(package).__path__
        modules += [importlib.import_module(f"{package}.{info.name}")
                    for info in pkgutil.iter_modules(path)]
    seen, objects = set(), []

    def add(obj, label):
        if id(obj) not in seen:
            seen.add(id(obj))
            objects.append(pytest.param(obj, id=label))

    for module in modules:
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if not callable(obj):
                continue
            add(obj, f"{module.__name__}.{name}")
            if inspect.isclass(obj):
                for method_name, member in vars(obj).items():
                    if isinstance(member, (staticmethod, classmethod)):
                        member = member.__func__
                    if not method_name.startswith("_") and inspect.isfunction(member):
                        add(member, f"{module.__name__}.{name}.{method_name}")
    return objects


def _documented_arguments(doc: str) -> set[str]:
    names, section = set(), None
    lines = doc.splitlines()
    for i, line in enumerate(lines):
        following = lines[i + 1] if i + 1 < len(lines) else ""
        if re.fullmatch(r"-{3,}", following.strip()):  # a numpydoc section header
            section = line.strip()
            continue
        if section in SECTIONS:
            match = re.match(r"^([\w*][\w*, ]*?)\s*:(\s|$)", line)
            if match:
                names.update(n.strip().lstrip("*") for n in match.group(1).split(","))
    return names


def _alias_docstring(obj) -> str:
    """The string literal after ``Name = <type>`` for a type alias (which cannot carry a
    ``__doc__``), found in the sources of the package."""
    import ast
    from pathlib import Path

    import flexilc

    names = {n for m in MODULES for n in importlib.import_module(m).__all__
             if getattr(importlib.import_module(m), n) is obj}
    for path in Path(flexilc.__file__).parent.rglob("*.py"):
        body = ast.parse(path.read_text()).body
        for node, following in zip(body[:-1], body[1:], strict=True):
            if (isinstance(node, ast.Assign) and any(getattr(t, "id", None) in names
                                                     for t in node.targets)
                    and isinstance(following, ast.Expr)
                    and isinstance(following.value, ast.Constant)
                    and isinstance(following.value.value, str)):
                return inspect.cleandoc(following.value.value)
    return ""


def _docstring(obj) -> str:
    if typing.get_origin(obj) is not None:  # a type alias such as Callable[[...], ...]
        return _alias_docstring(obj)
    doc = inspect.getdoc(obj) or ""
    if inspect.isclass(obj) and "__init__" in vars(obj) and vars(obj)["__init__"].__doc__:
        doc += "\n" + inspect.getdoc(vars(obj)["__init__"])
    return doc


@pytest.mark.parametrize("obj", _public_objects())
def test_public_object_documents_every_argument(obj):
    doc = _docstring(obj)
    assert doc.strip(), "no docstring"
    try:
        signature = inspect.signature(obj)
    except (TypeError, ValueError):  # a builtin without a signature: nothing to check
        return
    arguments = [p for p in signature.parameters if p not in ("self", "cls")]
    if typing.get_origin(obj) is not None:  # an alias's "arguments" are its call's
        arguments = []
    missing = [a for a in arguments if a not in _documented_arguments(doc)]
    assert not missing, f"undocumented arguments: {missing}"


def test_the_checker_sees_a_missing_argument():
    def documented(a, b):
        """Add.

        Parameters
        ----------
        a : float
            First.

        Returns
        -------
        b : float
            Not a parameter section: does not count.
        """

    assert _documented_arguments(inspect.getdoc(documented)) == {"a"}
