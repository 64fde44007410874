"""Frozen earlier copies of the online critic that the acting CEM averages with it (a snapshot ensemble)."""

from collections.abc import Sequence

import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from torch import nn


class CriticSnapshots(nn.Module):
    """
    A ring of frozen critic copies: :meth:`take` overwrites the oldest one with the online critic's weights.

    Only the copies taken so far are :meth:`active`, so a fresh policy acts on its online critic alone until the
    first snapshot. The count of snapshots taken is a buffer, saved and loaded with the policy.

    :param critics: The copies (their weights are overwritten by :meth:`take`).
    """

    def __init__(self, critics: Sequence[ContinuousCritic]) -> None:
        super().__init__()
        if not critics:
            raise ValueError("CriticSnapshots needs at least one critic")
        self.critics = nn.ModuleList(critics)
        for critic in self.critics:
            critic.set_training_mode(False)
            critic.requires_grad_(False)
        self.register_buffer("n_taken", th.zeros((), dtype=th.long))

    @classmethod
    def of(cls, critics: Sequence[ContinuousCritic]) -> "CriticSnapshots":
        """
        :param critics: Critics to act with as they are (e.g. those of earlier checkpoints); they are not copied.
        :return: Snapshots with every critic active.
        """
        snapshots = cls(critics)
        snapshots.n_taken.fill_(len(critics))
        return snapshots

    def take(self, critic: ContinuousCritic) -> None:
        """
        :param critic: The online critic; its weights and buffers replace the oldest snapshot's.
        """
        slot = int(self.n_taken) % len(self.critics)
        self.critics[slot].load_state_dict(critic.state_dict())
        self.n_taken += 1

    def active(self) -> list[ContinuousCritic]:
        """
        :return: The snapshots taken so far (all of them once the ring is full).
        """
        return list(self.critics)[: min(int(self.n_taken), len(self.critics))]
