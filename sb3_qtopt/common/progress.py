"""
Progress of long work (data collection, pre-training, learning) behind one small interface.

In a terminal: a tqdm bar (rich when available). Elsewhere (output redirected to a log file: ``nohup``, cluster jobs,
CI) a bar shows nothing until the work ends, so a plain line with the count, the rate and the time left is printed
every ``SB3_QTOPT_PROGRESS_INTERVAL`` seconds (default 30) instead.
"""

import math
import os
import sys
import time
import warnings
from typing import Any

from stable_baselines3.common.callbacks import ProgressBarCallback

#: Environment variable: seconds between two progress lines when the output is not a terminal.
INTERVAL_ENV = "SB3_QTOPT_PROGRESS_INTERVAL"
DEFAULT_INTERVAL_S = 30.0


def progress_interval_s(interval_s: float | None = None) -> float:
    """
    :param interval_s: Seconds between two progress lines (``None``: ``SB3_QTOPT_PROGRESS_INTERVAL``, else 30).
    :return: The interval in seconds.
    """
    if interval_s is None:
        value = os.environ.get(INTERVAL_ENV, "").strip()
        try:
            interval_s = float(value) if value else DEFAULT_INTERVAL_S
        except ValueError:
            raise ValueError(f"{INTERVAL_ENV}={value!r} is not a number of seconds") from None
    if not interval_s > 0 or not math.isfinite(interval_s):
        raise ValueError(f"the progress interval must be a positive number of seconds, got {interval_s!r}")
    return float(interval_s)


def output_is_terminal() -> bool:
    """
    :return: Whether standard output (where the bars and the lines go) is an interactive terminal.
    """
    isatty = getattr(sys.stdout, "isatty", None)
    try:
        return bool(isatty and isatty())
    except ValueError:  # closed stream
        return False


def _duration(seconds: float) -> str:
    seconds = max(0, round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60:02d} min"


class _NoBar:
    """Stand-in for a disabled progress bar: a context manager whose ``update`` does nothing."""

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> "_NoBar":
        return self

    def __exit__(self, *args: Any) -> None:
        pass


class ProgressLines:
    """
    Progress as plain lines, for output that is not a terminal: a context manager with ``update(n)``, like the bar.

    One line when the work starts, one every ``interval_s`` seconds (at an ``update``), one when it ends.

    :param total: Number of items.
    :param desc: Label of the lines.
    :param unit: Name of the items.
    :param interval_s: Seconds between two lines (``None``: see :func:`progress_interval_s`).
    """

    def __init__(self, total: int, desc: str, unit: str = "steps", interval_s: float | None = None) -> None:
        self.total = int(total)
        self.desc = desc
        self.unit = unit
        self.interval_s = progress_interval_s(interval_s)
        self.done = 0
        self._start = self._last = time.perf_counter()
        self._closed = False
        self._print(f"{self.desc}:   0% 0/{self.total} {self.unit}")

    def _print(self, line: str) -> None:
        print(line, flush=True)

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self._last >= self.interval_s and self.done < self.total:
            self._last = now
            self._print(self.line(now - self._start))

    def line(self, elapsed: float) -> str:
        """
        :param elapsed: Seconds since the work started.
        :return: The progress line: share done, count, rate, time spent and time left.
        """
        share = 100.0 * self.done / self.total if self.total > 0 else 100.0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        head = f"{self.desc}: {share:3.0f}% {self.done}/{self.total} {self.unit}"
        if self.done >= self.total:
            return f"{head} in {_duration(elapsed)} ({rate:.1f} {self.unit}/s)"
        left = f", about {_duration((self.total - self.done) / rate)} left" if rate > 0 else ""
        return f"{head}, {rate:.1f} {self.unit}/s, {_duration(elapsed)} elapsed{left}"

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._print(self.line(time.perf_counter() - self._start))

    def __enter__(self) -> "ProgressLines":
        return self

    def __exit__(self, *args: Any) -> None:
        self.close()


def progress_bar_context(total: int, enabled: bool, desc: str, *, unit: str = "it", interval_s: float | None = None) -> Any:
    """
    Progress of ``total`` items: a tqdm (rich) bar in a terminal, :class:`ProgressLines` when the output is not a
    terminal, a no-op stand-in when disabled. All are context managers with ``update(n)``.

    :param total: Number of items.
    :param enabled: Whether to show progress.
    :param desc: Label of the bar or lines.
    :param unit: Name of the items (lines only).
    :param interval_s: Seconds between two lines (``None``: ``SB3_QTOPT_PROGRESS_INTERVAL``, else 30).
    :return: The bar.
    """
    if not enabled:
        return _NoBar()
    if not output_is_terminal():
        return ProgressLines(total, desc, unit, interval_s)
    try:
        from tqdm import TqdmExperimentalWarning
        from tqdm.rich import tqdm
    except ImportError:  # rich not installed
        from tqdm import tqdm

        return tqdm(total=total, desc=desc)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=TqdmExperimentalWarning)
        return tqdm(total=total, desc=desc)


class ProgressCallback(ProgressBarCallback):
    """
    SB3's progress bar of ``learn()`` (what ``learn(progress_bar=True)`` shows in a terminal), written as
    :class:`ProgressLines` when the output is not a terminal, where SB3's rich bar shows nothing until the end.

    :param interval_s: Seconds between two lines (``None``: ``SB3_QTOPT_PROGRESS_INTERVAL``, else 30).
    """

    def __init__(self, interval_s: float | None = None) -> None:
        # Not SB3's __init__: it requires tqdm and rich, which lines do without.
        super(ProgressBarCallback, self).__init__()
        self.interval_s = progress_interval_s(interval_s) if interval_s is not None else None
        self.pbar: Any = None

    def _on_training_start(self) -> None:
        # Steps done in earlier learn() calls are not part of this one.
        total = self.locals["total_timesteps"] - self.model.num_timesteps
        self.pbar = progress_bar_context(total, True, "training", unit="steps", interval_s=self.interval_s)

    def _on_step(self) -> bool:
        self.pbar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if hasattr(self.pbar, "refresh"):
            self.pbar.refresh()
        self.pbar.close()
