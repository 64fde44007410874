"""Callbacks shared by the algorithms of this package."""

import time

from stable_baselines3.common.callbacks import BaseCallback


class OfflinePretrainCallback(BaseCallback):
    """
    Run ``gradient_steps`` updates on what the replay buffer holds before the first online step.

    Put it after the callback that pre-fills the buffer (e.g. :class:`~sb3_qtopt.PDExpertCallback`) in
    the callback list: the critics then start the online phase with the offline data already fitted,
    which costs wall-clock time but no environment steps. It runs once per model (not again when
    ``learn()`` is called a second time).

    :param gradient_steps: Number of gradient steps on the buffer contents.
    :param batch_size: Minibatch size (``None``: the model's ``batch_size``).
    :param chunk: Gradient steps between two log dumps / progress lines.
    :param verbose: Verbosity level: 0 silent, 1 progress lines.
    """

    def __init__(self, gradient_steps: int, batch_size: int | None = None, chunk: int = 1000, verbose: int = 0) -> None:
        super().__init__(verbose)
        if gradient_steps < 0:
            raise ValueError(f"gradient_steps must be >= 0, got {gradient_steps}")
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        self.gradient_steps = gradient_steps
        self.batch_size = batch_size
        self.chunk = chunk
        self.done_steps = 0

    def _on_training_start(self) -> None:
        if self.done_steps >= self.gradient_steps or getattr(self.model, "_offline_pretrained", False):
            return
        buffer = self.model.replay_buffer
        if buffer is None or buffer.size() == 0:
            raise RuntimeError("OfflinePretrainCallback: the replay buffer is empty; put it after the data-filling callback")
        batch_size = self.batch_size or self.model.batch_size
        start = time.perf_counter()
        while self.done_steps < self.gradient_steps:
            steps = min(self.chunk, self.gradient_steps - self.done_steps)
            self.model.train(gradient_steps=steps, batch_size=batch_size)
            self.done_steps += steps
            self.logger.record("pretrain/gradient_steps", self.done_steps)
            self.logger.record("pretrain/time_s", time.perf_counter() - start)
            if self.verbose >= 1:
                print(f"offline pre-training: {self.done_steps}/{self.gradient_steps} gradient steps", flush=True)
        self.model._offline_pretrained = True  # type: ignore[attr-defined]

    def _on_step(self) -> bool:
        return True
