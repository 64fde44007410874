"""A plain ``pip install sb3-qtopt`` has neither ray nor minari (extras ``distributed`` and ``minari``)."""

import subprocess
import sys
import textwrap

import pytest

# Runs in a fresh interpreter where importing ray or minari fails as it does when they are not installed
WITHOUT_RAY_AND_MINARI = textwrap.dedent(
    """
    import importlib.abc, sys

    class Uninstalled(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("ray", "minari"):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, Uninstalled())
    """
)


def run_without_ray_and_minari(code: str) -> str:
    result = subprocess.run(
        [sys.executable, "-c", WITHOUT_RAY_AND_MINARI + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


@pytest.mark.slow
def test_sb3_qtopt_imports_and_trains_without_ray_and_minari(tmp_path):
    out = run_without_ray_and_minari(
        f"""
        import panda_gym
        import sb3_qtopt
        from sb3_qtopt import PDExpertCallback, QTOpt

        model = QTOpt("MultiInputPolicy", "PandaReach-v3", learning_starts=100, batch_size=32,
                      policy_kwargs=dict(net_arch=[32, 32]), seed=0)
        # .npz offline data need no Minari either
        expert = PDExpertCallback(n_offline_steps=100, dataset_path={str(tmp_path / "reach.npz")!r}, seed=0)
        model.learn(300, callback=expert)
        assert model.num_timesteps == 300 and model._n_updates > 0 and model.replay_buffer.size() >= 100
        assert not [name for name in sys.modules if name.split(".")[0] in ("ray", "minari")]
        print("trained")
        """
    )
    assert "trained" in out and (tmp_path / "reach.npz").is_file()


def test_distributed_and_minari_name_their_extra_when_missing():
    out = run_without_ray_and_minari(
        """
        import sb3_qtopt.distributed
        from sb3_qtopt import load_minari_dataset, save_minari_dataset
        from sb3_qtopt.distributed import DistributedOptions, learn

        DistributedOptions()  # the options need no Ray
        for call in (lambda: learn(None, 100), lambda: load_minari_dataset("qtopt/reach-v0"),
                     lambda: save_minari_dataset(None, "qtopt/reach-v0", None, None)):
            try:
                call()
            except ImportError as error:
                print(error)
        """
    )
    lines = out.splitlines()
    assert lines[0] == 'sb3_qtopt.distributed.learn needs ray, which is not installed: pip install "sb3-qtopt[distributed]"'
    assert lines[1] == lines[2] == 'A Minari dataset needs minari, which is not installed: pip install "sb3-qtopt[minari]"'
