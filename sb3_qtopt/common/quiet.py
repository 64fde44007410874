"""
Output of the simulators that a user cannot act on, silenced where this package makes envs; nothing else is hidden.

- pybullet prints ``argv[0]=--background_color_red=...`` (three lines) from C each time panda-gym connects a
  simulator, i.e. for every env (and in every Ray collector), and ``pybullet build time: ...`` when it is imported.
- gymnasium-robotics 1.4 prints a notice about the Adroit hand's rewards on stderr when it is imported, also when
  only Fetch is used.
"""

import contextlib
import os
import sys
from collections.abc import Iterator
from typing import Any

# Set on panda-gym's module once its simulator connections are silenced (idempotence).
_PATCHED = "__sb3_qtopt_quiet__"


@contextlib.contextmanager
def quiet_c_output(streams: tuple[str, ...] = ("stdout",)) -> Iterator[None]:
    """
    Send what C code writes on the file descriptors of ``streams`` to ``/dev/null`` while the block runs; Python's
    streams are flushed first. A stream whose descriptor cannot be redirected (no ``fileno``) is left as it is.

    :param streams: ``"stdout"`` and / or ``"stderr"``.
    """
    saved: list[tuple[int, int]] = []
    flush = _libc_fflush()
    with contextlib.ExitStack() as stack:
        for name in streams:
            stream = getattr(sys, f"__{name}__", None)
            with contextlib.suppress(Exception):
                getattr(sys, name).flush()
                stream.flush()  # type: ignore[union-attr]
            try:
                fd = stream.fileno()  # type: ignore[union-attr]
                saved.append((fd, os.dup(fd)))
            except (OSError, ValueError, AttributeError):
                continue
        if saved:
            devnull = stack.enter_context(open(os.devnull, "w"))
            for fd, _ in saved:
                os.dup2(devnull.fileno(), fd)
        try:
            yield
        finally:
            # C's stdout is fully buffered when it is not a terminal: write its buffer while it still goes nowhere.
            flush()
            for fd, copy in saved:
                os.dup2(copy, fd)
                os.close(copy)


def _libc_fflush() -> Any:
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        return lambda: libc.fflush(None)
    except (OSError, AttributeError):  # no C library to flush (not POSIX): only Python's streams are flushed
        return lambda: None


def silence_pybullet_connect() -> None:
    """
    Make panda-gym's simulator connections quiet: its ``bullet_client.BulletClient`` is created under
    :func:`quiet_c_output`, so pybullet's ``argv[...]`` lines are not printed (the ``pybullet build time`` line
    neither, when this call imports pybullet). Idempotent; does nothing without panda-gym.
    """
    if "pybullet" not in sys.modules:
        try:
            # Only this import statement: its one line on stderr is all pybullet writes there.
            with quiet_c_output(("stdout", "stderr")):
                import pybullet  # noqa: F401
        except ImportError:
            return
    try:
        import panda_gym.pybullet as panda_pybullet
    except ImportError:
        return
    if getattr(panda_pybullet, _PATCHED, False):
        return
    bullet_client = panda_pybullet.bc.BulletClient

    class QuietBulletClient(bullet_client):  # type: ignore[misc, valid-type]
        """pybullet's ``BulletClient``, connected without printing its command-line options."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            with quiet_c_output():
                super().__init__(*args, **kwargs)

    # Only the name panda-gym's module looks up is replaced: pybullet_utils itself is left as it is.
    namespace = type(panda_pybullet.bc)("pybullet_utils.bullet_client")
    namespace.__dict__.update(vars(panda_pybullet.bc))
    namespace.BulletClient = QuietBulletClient
    panda_pybullet.bc = namespace
    setattr(panda_pybullet, _PATCHED, True)


def drop_adroit_notice() -> None:
    """
    Drop the notice about the Adroit hand's rewards that gymnasium-robotics prints when it is imported (its
    ``farama_notifications`` entry for the installed version, and only when it is that notice). Call it before
    gymnasium-robotics is imported; it imports neither gymnasium-robotics nor MuJoCo.
    """
    try:
        from importlib.metadata import PackageNotFoundError, version

        from farama_notifications import notifications
    except ImportError:
        return
    try:
        installed = version("gymnasium-robotics")
    except PackageNotFoundError:
        return
    notices = notifications.get("gymnasium_robotics", {})
    if isinstance(notices, dict) and str(notices.get(installed, "")).startswith("AdroitHand"):
        del notices[installed]
