"""Callbacks shared by the algorithms of this package."""

import time
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ProgressBarCallback

from sb3_qtopt.common.progress import progress_bar_context


def _has_progress_bar_callback(callback: Any) -> bool:
    if isinstance(callback, ProgressBarCallback):
        return True
    if isinstance(callback, CallbackList):
        return any(_has_progress_bar_callback(child) for child in callback.callbacks)
    return False


def learn_shows_progress(callback: BaseCallback) -> bool:
    """
    Whether the ``learn()`` call that ``callback`` runs in shows a progress bar.

    True for ``learn(progress_bar=True)`` and for a :class:`~stable_baselines3.common.callbacks.ProgressBarCallback`
    among the callbacks (what rl-zoo3's ``--progress`` adds). Callbacks that work before the first step (data
    generation, pre-training) use it to show their own progress only when the run shows one. Valid from
    ``_on_training_start`` on (it reads ``callback.locals``, the locals of ``learn``).

    :param callback: A callback of the running ``learn()``.
    :return: Whether that run shows a progress bar.
    """
    learn_locals = getattr(callback, "locals", None) or {}
    return bool(learn_locals.get("progress_bar")) or _has_progress_bar_callback(learn_locals.get("callback"))


class SettledCheckpointMixin:
    """
    Timing of a checkpoint callback (put it before the callback class in the bases): a checkpoint that
    :meth:`_checkpoint_due` requests at step ``N`` is written by :meth:`_save_checkpoint` once the model, the replay
    buffer, the counters and the env agree, so that loading it and calling ``learn(reset_num_timesteps=False)``
    continues the same run.

    SB3 calls ``on_step`` after ``env.step`` but before the step's transition is stored and before its gradient
    steps. The checkpoint is therefore written at the next ``on_rollout_start`` (after ``train()``), and with one env
    only once an episode has ended there: an env's physics state in mid-episode cannot be saved, but the
    :class:`~sb3_qtopt.common.wrappers.ResumableWrapper` state re-creates the episode that follows a finished one.
    With several envs, whose episodes rarely end together, it waits for ``train()`` only. A checkpoint still due when
    ``learn()`` ends is written at ``on_training_end``.

    :cvar save_at_once: Write in ``on_step`` itself, for learners that call it only after the whole episode is
        stored and trained on (``sb3_qtopt.distributed``).
    """

    save_at_once: bool = False
    _checkpoint_requested: bool = False
    _episode_ended: bool = True
    _rollout_stored: bool = False

    def _checkpoint_due(self) -> bool:
        """
        :return: Whether a checkpoint is wanted at this step (called in every ``on_step``).
        """
        raise NotImplementedError

    def _save_checkpoint(self) -> None:
        raise NotImplementedError

    def _write_requested_checkpoint(self) -> None:
        self._checkpoint_requested = False
        self._save_checkpoint()

    def _on_step(self) -> bool:
        dones = self.locals.get("dones")  # type: ignore[attr-defined]
        self._episode_ended = dones is None or len(dones) != 1 or bool(dones[0])
        self._rollout_stored = False
        if self._checkpoint_due():
            self._checkpoint_requested = True
        if self._checkpoint_requested and self.save_at_once:
            self._write_requested_checkpoint()
        return True

    def _on_rollout_start(self) -> None:
        if self._checkpoint_requested and self._episode_ended:
            self._write_requested_checkpoint()

    def _on_rollout_end(self) -> None:
        self._rollout_stored = True

    def _on_training_end(self) -> None:
        # Not after an interruption inside a rollout (rl-zoo3 calls on_training_end on Ctrl-C): its last
        # transition is not stored yet.
        if self._checkpoint_requested and self._rollout_stored:
            self._write_requested_checkpoint()


class OfflinePretrainCallback(BaseCallback):
    """
    Run ``gradient_steps`` updates on what the replay buffer holds before the first online step.

    Put it after the callback that pre-fills the buffer (e.g. :class:`~sb3_qtopt.PDExpertCallback`) in
    the callback list: the critics then start the online phase with the offline data already fitted,
    which costs wall-clock time but no environment steps. It runs once per model (not again when
    ``learn()`` is called a second time).

    Progress: a progress bar when ``progress_bar=True`` or when the run shows one (``learn(progress_bar=True)``,
    rl-zoo3's ``--progress``); otherwise a line every ``chunk`` gradient steps (and at least every
    ``line_interval_s`` seconds) when this callback's or the model's ``verbose`` is 1 or more; else nothing.

    :param gradient_steps: Number of gradient steps on the buffer contents.
    :param batch_size: Minibatch size (``None``: the model's ``batch_size``).
    :param chunk: Gradient steps between two records of ``pretrain/*`` in the logger and two progress lines.
    :param progress_bar: Show a progress bar (also shown when the run shows one).
    :param line_interval_s: Longest time between two progress lines, in seconds.
    :param verbose: Verbosity level: 0 silent (unless the model is verbose), 1 progress lines.
    """

    #: Gradient steps per ``train()`` call while a bar or lines are shown: often enough to update them.
    update_every = 50

    def __init__(
        self,
        gradient_steps: int,
        batch_size: int | None = None,
        chunk: int = 1000,
        progress_bar: bool = False,
        line_interval_s: float = 30.0,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if gradient_steps < 0:
            raise ValueError(f"gradient_steps must be >= 0, got {gradient_steps}")
        if chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        if line_interval_s <= 0:
            raise ValueError(f"line_interval_s must be positive, got {line_interval_s}")
        self.gradient_steps = gradient_steps
        self.batch_size = batch_size
        self.chunk = chunk
        self.progress_bar = progress_bar
        self.line_interval_s = line_interval_s
        self.done_steps = 0

    def _progress_mode(self) -> str:
        """``"bar"``, ``"lines"`` or ``"none"``."""
        if self.progress_bar or learn_shows_progress(self):
            return "bar"
        if self.verbose >= 1 or getattr(self.model, "verbose", 0) >= 1:
            return "lines"
        return "none"

    def _on_training_start(self) -> None:
        if self.done_steps >= self.gradient_steps or getattr(self.model, "_offline_pretrained", False):
            return
        buffer = self.model.replay_buffer
        if buffer is None or buffer.size() == 0:
            raise RuntimeError("OfflinePretrainCallback: the replay buffer is empty; put it after the data-filling callback")
        batch_size = self.batch_size or self.model.batch_size
        mode = self._progress_mode()
        total = self.gradient_steps
        step = self.chunk if mode == "none" else min(self.chunk, self.update_every)
        if mode == "lines":
            print(
                f"offline pre-training: {total - self.done_steps} gradient steps on {buffer.size() * buffer.n_envs} "
                f"buffered transitions (batch {batch_size})",
                flush=True,
            )
        start = last_line = time.perf_counter()
        first_step = self.done_steps
        with progress_bar_context(total, mode == "bar", "offline pre-training") as bar:
            bar.update(self.done_steps)
            while self.done_steps < total:
                # Up to the next multiple of ``step`` (and of ``chunk``, where the logger records)
                steps = min(step - self.done_steps % step, total - self.done_steps)
                self.model.train(gradient_steps=steps, batch_size=batch_size)
                self.done_steps += steps
                bar.update(steps)
                now = time.perf_counter()
                at_chunk = self.done_steps % self.chunk == 0 or self.done_steps == total
                if at_chunk:
                    self.logger.record("pretrain/gradient_steps", self.done_steps)
                    self.logger.record("pretrain/time_s", now - start)
                if mode == "lines" and (at_chunk or now - last_line >= self.line_interval_s):
                    last_line = now
                    print(self._progress_line(total, self.done_steps - first_step, now - start), flush=True)
        self.model._offline_pretrained = True  # type: ignore[attr-defined]

    def _progress_line(self, total: int, done_here: int, elapsed: float) -> str:
        rate = done_here / elapsed if elapsed > 0 else float("inf")
        left = (total - self.done_steps) / rate if rate > 0 else float("inf")
        eta = f", about {left:.0f} s left" if self.done_steps < total else ""
        return f"offline pre-training: {self.done_steps}/{total} gradient steps ({elapsed:.0f} s, {rate:.0f} steps/s{eta})"

    def _on_step(self) -> bool:
        return True
