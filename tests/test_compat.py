"""An SB3 or rl-zoo3 upgrade that removes an internal we use fails here, naming the symbol."""

from importlib.metadata import version

import pytest
from packaging.version import Version

from sb3_qtopt.common.compat import RL_ZOO3_PRIVATE_NAMES, SB3_PRIVATE_NAMES, missing_names


@pytest.mark.parametrize(("library", "names"), [("stable-baselines3", SB3_PRIVATE_NAMES), ("rl-zoo3", RL_ZOO3_PRIVATE_NAMES)])
def test_private_names_still_exist(library, names):
    missing = missing_names(names)
    assert not missing, f"{library} {version(library)} no longer has: {', '.join(missing)}"


def test_missing_names_are_reported():
    assert missing_names(("sb3_qtopt.common.compat:missing_names", "sb3_qtopt.common.compat:nothing_here")) == [
        "sb3_qtopt.common.compat:nothing_here"
    ]


def test_installed_versions_are_inside_the_pins():
    assert Version("2.6") <= Version(version("stable-baselines3")) < Version("3")
    assert Version("2.6") <= Version(version("rl-zoo3")) < Version("3")


def test_import_is_light():
    import subprocess
    import sys

    heavy = (
        "panda_gym",
        "pybullet",
        "rl_zoo3",
        "optuna",
        "sb3_contrib",
        "scipy",
        "ray",
        "minari",
        "mujoco",
        "gymnasium_robotics",
    )
    code = f"import sys, sb3_qtopt; print([m for m in {heavy!r} if m in sys.modules])"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == "[]", f"import sb3_qtopt loads {loaded}"


def test_every_zoo_patch_is_listed_with_its_reasons():
    pytest.importorskip("rl_zoo3")
    import rl_zoo3.exp_manager
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    import zoo_plugin
    from sb3_qtopt.common.compat import RL_ZOO3_PATCHES
    from zoo_plugin.registration import _WRAPPED

    zoo_plugin.register()
    listed = {patch.name for patch in RL_ZOO3_PATCHES}
    unlisted, seen_dicts = [], set()
    for module in (rl_zoo3.utils, rl_zoo3.hyperparams_opt, rl_zoo3.exp_manager):  # import order: defined before used
        for attribute, value in vars(module).items():
            if getattr(value, _WRAPPED, False):
                names = {f"{module.__name__}:{attribute}", f"{value.__module__}:{value.__qualname__}"}
                unlisted += [] if names & listed else [f"{module.__name__}:{attribute}"]
            elif isinstance(value, dict) and id(value) not in seen_dicts:
                seen_dicts.add(id(value))  # a registry imported by a later module is listed where it is defined
                if any(getattr(item, _WRAPPED, False) for item in value.values()):
                    unlisted += [] if f"{module.__name__}:{attribute}" in listed else [f"{module.__name__}:{attribute}"]
    manager = rl_zoo3.exp_manager.ExperimentManager
    unlisted += [
        f"rl_zoo3.exp_manager:ExperimentManager.{attribute}"
        for attribute, value in vars(manager).items()
        if getattr(value, _WRAPPED, False) and f"rl_zoo3.exp_manager:ExperimentManager.{attribute}" not in listed
    ]
    assert not unlisted, f"zoo_plugin patches rl-zoo3 names that compat.RL_ZOO3_PATCHES does not list: {unlisted}"
    assert "qtopt" in rl_zoo3.utils.ALGOS and "rl_zoo3.utils:ALGOS" in listed
    for patch in RL_ZOO3_PATCHES:
        assert patch.change and patch.why and patch.upstream, patch.name
