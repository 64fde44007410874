"""Policy copies for actors: how to build one, which weights travel, and QTOpt's own acting/target code on them."""

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule

from sb3_qtopt.qtopt.policies import QTOptPolicy
from sb3_qtopt.qtopt.qtopt import QTOpt

StateDict = dict[str, th.Tensor]


@dataclass
class PolicySpec:
    """
    What an actor needs to build its own copy of the learner's policy (no weights: those come as snapshots).

    :param policy_class: The model's policy class.
    :param kwargs: Its constructor parameters.
    """

    policy_class: type[QTOptPolicy]
    kwargs: dict[str, Any]

    @classmethod
    def of(cls, policy: QTOptPolicy) -> "PolicySpec":
        """
        :param policy: The learner's policy.
        :return: Its spec.
        """
        kwargs = policy._get_constructor_parameters()
        # The policy's own lr_schedule is a bound method: pickling it would ship the whole policy (maybe on a GPU).
        kwargs["lr_schedule"] = ConstantSchedule(0.0)
        return cls(type(policy), kwargs)

    def build(self, device: th.device | str = "cpu") -> QTOptPolicy:
        """
        :param device: Torch device of the copy.
        :return: A policy in evaluation mode.
        """
        policy = self.policy_class(**self.kwargs).to(device)
        policy.set_training_mode(False)
        return policy


def cpu_state(module: th.nn.Module) -> StateDict:
    """
    :param module: A network of the learner (on any device).
    :return: A detached CPU copy of its state dict, ready for ``ray.put``.
    """
    return {name: tensor.detach().to("cpu", copy=True) for name, tensor in module.state_dict().items()}


def target_snapshot(model: QTOpt) -> dict[str, StateDict]:
    """
    :param model: The learner's model.
    :return: What a Bellman updater needs: the Polyak target's and the lagged target's weights.
    """
    return {"critic_target": cpu_state(model.critic_target), "critic_lagged": cpu_state(model.critic_lagged)}


def policy_snapshot(model: QTOpt) -> dict[str, StateDict]:
    """
    :param model: The learner's model.
    :return: What a collector needs to act: the online critic's weights.
    """
    return {"critic": cpu_state(model.critic)}


def load_snapshot(policy: QTOptPolicy, snapshot: dict[str, StateDict]) -> None:
    """
    :param policy: An actor's policy copy.
    :param snapshot: Weights by network name (``critic``, ``critic_target``, ``critic_lagged``).
    """
    for name, state in snapshot.items():
        getattr(policy, name).load_state_dict(state)


class AlgorithmView:
    """
    The parts of a ``QTOpt`` model an actor needs, running QTOpt's *own* ``td_target`` and ``predict``.

    The two methods are QTOpt's functions, not copies, so a Bellman updater's targets and a collector's exploration
    are those of the synchronous algorithm by construction (``tests/test_distributed.py`` checks targets bit for bit).

    :param policy: The actor's policy copy.
    :param gamma: Discount factor.
    :param target_bounds: Clip of the TD targets, or ``None``.
    :param next_action_candidates: Score the batch's stored next action in the target CEM.
    :param exploration_epsilon: Probability of a uniformly random action when acting stochastically.
    :param action_space: The env's action space.
    """

    td_target = QTOpt.td_target
    predict = QTOpt.predict

    def __init__(
        self,
        policy: QTOptPolicy,
        gamma: float,
        target_bounds: tuple[float, float] | None,
        next_action_candidates: bool,
        exploration_epsilon: float,
        action_space: spaces.Space,
    ) -> None:
        self.policy = policy
        self.gamma = gamma
        self.target_bounds = target_bounds
        self.next_action_candidates = next_action_candidates
        self.exploration_epsilon = exploration_epsilon
        self.action_space = action_space

    @classmethod
    def settings_of(cls, model: QTOpt) -> dict[str, Any]:
        """
        :param model: The learner's model.
        :return: The constructor arguments besides ``policy``.
        """
        return dict(
            gamma=model.gamma,
            target_bounds=model.target_bounds,
            next_action_candidates=model.next_action_candidates,
            exploration_epsilon=model.exploration_epsilon,
            action_space=model.action_space,
        )


def seeded_td_target(view: Any, replay_data: Any, seed: int) -> th.Tensor:
    """
    ``view.td_target(replay_data)`` with the target CEM's noise drawn from ``seed``: the same batch, snapshot and seed
    give the same targets in any process (the caller's global torch generator is left as it was).

    :param view: A QTOpt model or an :class:`AlgorithmView`.
    :param replay_data: A batch (``observations``/``actions`` may be ``None``: targets do not read them).
    :param seed: Seed of the CEM noise.
    :return: Targets ``(batch, 1)``.
    """
    devices = [replay_data.rewards.device] if replay_data.rewards.device.type == "cuda" else []
    with th.random.fork_rng(devices=devices):
        th.manual_seed(seed)
        return view.td_target(replay_data)


def batch_to(replay_data: Any, device: th.device | str, slim: bool = False) -> Any:
    """
    :param replay_data: An SB3 samples named tuple (any of SB3's or :class:`GoalReplayBufferSamples`).
    :param device: Target device.
    :param slim: Drop ``observations`` and ``actions`` (a Bellman updater does not read them): half the bytes.
    :return: The same tuple type with its tensors on ``device``.
    """

    def move(value: Any) -> Any:
        if isinstance(value, th.Tensor):
            return value.to(device)
        if isinstance(value, dict):
            return {key: move(item) for key, item in value.items()}
        return value

    moved = {name: move(value) for name, value in replay_data._asdict().items()}
    if slim:
        moved.update(observations=None, actions=None)
    return type(replay_data)(**moved)


def draw_seeds(rng: np.random.Generator, n: int) -> list[int]:
    """
    :param rng: The learner's generator of CEM seeds.
    :param n: Number of seeds.
    :return: ``n`` seeds for :func:`seeded_td_target`.
    """
    return [int(seed) for seed in rng.integers(0, 2**62, size=n)]
