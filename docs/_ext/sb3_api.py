"""``.. sb3-api:: package``: the API page of one package, made from its ``__all__``.

Each public object is documented once, on the page of its home package, so a name that several packages export (the
top level re-exports the main classes) gets one entry and cross-references from the others. The home of an object is
``sb3_qtopt`` when the top level exports it, otherwise the deepest package exporting it whose name starts the object's
``__module__`` (else the first package exporting it). Moving a class between packages then needs no edit here.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from types import ModuleType

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

ROOT = "sb3_qtopt"


def public_packages(root: str = ROOT) -> list[str]:
    """The packages under ``root`` (``root`` included) that declare ``__all__``, in import-path order.

    :param root: name of the top-level package
    :return: package names
    """
    package = importlib.import_module(root)
    names = [root]
    for info in pkgutil.walk_packages(package.__path__, prefix=f"{root}."):
        if info.ispkg and hasattr(importlib.import_module(info.name), "__all__"):
            names.append(info.name)
    return sorted(names)


def home_of(name: str, package: str, packages: list[str]) -> str:
    """The package whose page documents ``package.name``.

    :param name: a name of ``package.__all__``
    :param package: the package that exports it
    :param packages: every package with an ``__all__`` (:func:`public_packages`)
    :return: the home package's name
    """
    obj = getattr(importlib.import_module(package), name)
    exporters = [p for p in packages if name in _all(p) and getattr(importlib.import_module(p), name) is obj]
    if ROOT in exporters or not (inspect.isclass(obj) or inspect.isfunction(obj)):
        # Data (constants) cannot be told apart by identity: each package documents its own, unless the top exports it.
        return ROOT if ROOT in exporters else package
    defining = getattr(obj, "__module__", "") or ""
    prefixes = [p for p in exporters if defining == p or defining.startswith(p + ".")]
    return max(prefixes, key=len) if prefixes else exporters[0]


def _all(package: str) -> list[str]:
    module: ModuleType = importlib.import_module(package)
    return list(getattr(module, "__all__", []))


class PackageAPI(SphinxDirective):
    """Documents the public names of one package: autodoc entries for those it is home to, links for the others."""

    required_arguments = 1

    def run(self) -> list[nodes.Node]:
        package = self.arguments[0]
        packages = public_packages()
        names = sorted(_all(package), key=lambda n: (n.startswith("_"), n.lower()))
        homes = {name: home_of(name, package, packages) for name in names}
        # A table of contents: every name of the page, those documented elsewhere linked to their entry.
        lines = [f".. automodule:: {package}", "   :no-members:", ""]
        lines += [f"- :py:obj:`{name} <{homes[name]}.{name}>`" for name in names] + [""]
        elsewhere = []
        for name in names:
            home = homes[name]
            if home != package:
                elsewhere.append(f"- ``{name}``: :py:obj:`{home}.{name}`")
                continue
            obj = getattr(importlib.import_module(package), name)
            if inspect.isclass(obj):
                lines += [f".. autoclass:: {package}.{name}", "   :members:", "   :show-inheritance:", ""]
            elif inspect.isfunction(obj):
                lines += [f".. autofunction:: {package}.{name}", ""]
            else:
                lines += [f".. autodata:: {package}.{name}", "   :no-value:", ""]
        if elsewhere:
            lines += ["Also exported here, documented with their home package:", "", *elsewhere, ""]
        container = nodes.container()
        nested_parse_with_titles(self.state, StringList(lines, source=f"<sb3-api {package}>"), container)
        return container.children


class ZooPatches(SphinxDirective):
    """``.. sb3-zoo-patches::``: the table of ``sb3_qtopt.common.compat.RL_ZOO3_PATCHES`` (name, change, why, upstream)."""

    def run(self) -> list[nodes.Node]:
        from sb3_qtopt.common.compat import RL_ZOO3_PATCHES

        def cell(text: str) -> str:
            # plain words from a Python string: no reST markup but its ``literals``
            return " ".join(text.split()).replace("|", "\\|").replace("*", "\\*")

        lines = [".. list-table::", "   :header-rows: 1", "   :widths: 20 30 30 20", ""]
        lines += ["   * - rl-zoo3 name", "     - what zoo_plugin does", "     - why", "     - what would make it unnecessary"]
        for patch in RL_ZOO3_PATCHES:
            lines += [f"   * - ``{patch.name}``", f"     - {cell(patch.change)}", f"     - {cell(patch.why)}"]
            lines += [f"     - {cell(patch.upstream)}"]
        container = nodes.container()
        nested_parse_with_titles(self.state, StringList(lines, source="<sb3-zoo-patches>"), container)
        return container.children


def _drop_type_docstrings(app, what, name, obj, options, lines: list[str]) -> None:
    # autodoc falls back to the type's docstring for a constant without a ``#:`` comment (dict's, for a mapping)
    if what in ("data", "attribute") and not inspect.isclass(obj) and lines:
        type_doc = inspect.getdoc(type(obj)) or ""
        if "\n".join(lines).strip() == type_doc.strip():
            lines.clear()


def setup(app) -> dict:
    app.add_directive("sb3-api", PackageAPI)
    app.add_directive("sb3-zoo-patches", ZooPatches)
    app.connect("autodoc-process-docstring", _drop_type_docstrings)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
