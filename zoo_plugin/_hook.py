"""
Interpreter start-up hook that registers QT-Opt with rl-zoo3 (standard library only).

``sb3_qtopt_zoo.pth`` (installed at the root of site-packages) runs ``install()`` when the
interpreter starts. That only puts a small finder in front of ``sys.meta_path``: nothing else is
imported, so ``python -c pass`` stays as fast as before and never loads torch or rl-zoo3. When
(and only when) a process imports one of the rl-zoo3 modules listed in ``PATCHED_MODULES``, the
finder lets the normal machinery find and load it, then calls the matching function of
:mod:`zoo_plugin.registration` on the freshly executed module, before any other module can bind
its names. This is needed because rl-zoo3 reads no entry points and builds the ``--algo`` choices
from ``rl_zoo3.utils.ALGOS`` before it imports ``--gym-packages``.
"""

from __future__ import annotations

import sys

# Importing ``typing`` costs milliseconds at every interpreter start: annotations only.
TYPE_CHECKING = False
if TYPE_CHECKING:
    from types import ModuleType
    from typing import Any

# rl-zoo3 module -> name of the function of ``zoo_plugin.registration`` that patches it.
PATCHED_MODULES: dict[str, str] = {
    "rl_zoo3.utils": "patch_utils",
    "rl_zoo3.hyperparams_opt": "patch_hyperparams_opt",
    "rl_zoo3.exp_manager": "patch_exp_manager",
}


def _apply_patch(fullname: str, module: ModuleType) -> None:
    """
    Run the registration function of one rl-zoo3 module.

    A failure only warns: a broken or half-installed sb3-qtopt must never break rl-zoo3 for the
    other algorithms (``--algo qtopt`` is then simply missing, and the warning says why).

    :param fullname: Name of the module that just finished executing.
    :param module: The module itself.
    """
    try:
        from zoo_plugin import registration

        getattr(registration, PATCHED_MODULES[fullname])(module)
    except Exception as exc:  # a broken install must not break rl-zoo3, see the docstring
        import warnings

        warnings.warn(f"sb3-qtopt could not register QT-Opt with rl-zoo3 ({fullname}): {exc!r}", RuntimeWarning, stacklevel=2)


class _PatchingLoader:
    """
    Loader proxy: executes the module with the real loader, then patches it.

    Every other attribute (``get_code``, ``get_source``, ``is_package``, resource readers, ...) is the
    real loader's, so tracebacks, ``inspect`` and ``importlib.resources`` behave as without the hook.

    :param loader: The loader found by the regular finders.
    :param fullname: Name of the module it loads.
    """

    def __init__(self, loader: Any, fullname: str) -> None:
        self._loader = loader
        self._fullname = fullname

    def create_module(self, spec: Any) -> ModuleType | None:
        create = getattr(self._loader, "create_module", None)
        return create(spec) if create is not None else None

    def exec_module(self, module: ModuleType) -> None:
        self._loader.exec_module(module)
        _apply_patch(self._fullname, module)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._loader, name)


class ZooImportHook:
    """
    ``sys.meta_path`` finder that wraps the loader of the rl-zoo3 modules we patch.

    It never finds anything itself: it asks the finders that come after it (so editable installs,
    zip imports, ... keep working) and only swaps the loader of the spec they return.
    """

    # Recognised across reloads of this module (``isinstance`` would not be).
    sb3_qtopt_zoo_hook = True

    def find_spec(self, fullname: str, path: Any = None, target: ModuleType | None = None) -> Any:
        if fullname not in PATCHED_MODULES:
            return None
        for finder in list(sys.meta_path):
            if getattr(finder, "sb3_qtopt_zoo_hook", False):
                continue
            find_spec = getattr(finder, "find_spec", None)
            if find_spec is None:
                continue
            spec = find_spec(fullname, path, target)
            if spec is None:
                continue
            loader = spec.loader
            if loader is not None and hasattr(loader, "exec_module") and not isinstance(loader, _PatchingLoader):
                spec.loader = _PatchingLoader(loader, fullname)
            return spec
        return None


def is_installed() -> bool:
    """
    :return: Whether a ``ZooImportHook`` is in ``sys.meta_path``.
    """
    return any(getattr(finder, "sb3_qtopt_zoo_hook", False) for finder in sys.meta_path)


def install() -> None:
    """
    Put the hook in front of ``sys.meta_path`` (idempotent) and patch the rl-zoo3 modules that were
    imported before it was installed (when called later than start-up, e.g. from a script).
    """
    if not is_installed():
        sys.meta_path.insert(0, ZooImportHook())
    # Dict order is import order of rl-zoo3 itself: utils, then hyperparams_opt, then exp_manager.
    for fullname in PATCHED_MODULES:
        module = sys.modules.get(fullname)
        if module is not None:
            _apply_patch(fullname, module)


def uninstall() -> None:
    """Remove the hook from ``sys.meta_path`` (modules already patched stay patched)."""
    sys.meta_path[:] = [finder for finder in sys.meta_path if not getattr(finder, "sb3_qtopt_zoo_hook", False)]
