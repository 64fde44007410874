"""Crash-safe files: atomic writes, stale temp-file clean-up and clear errors for damaged files."""

import contextlib
import glob
import os
import pathlib
import re
from collections.abc import Iterator
from typing import IO

TEMP_MARKER = ".tmp-"
# ``.<name>.tmp-<pid>``: the writer's pid tells a stale file (dead writer) from one being written.
_TEMP_PATTERN = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>\d+)$")


class CorruptFileError(ValueError):
    """A file written for resuming (model, replay buffer, state, dataset) is truncated or damaged."""


def temp_path_for(path: str | pathlib.Path) -> pathlib.Path:
    """
    :param path: Final path of a file.
    :return: The temporary path this process writes it to first (same folder, so ``os.replace`` is atomic).
    """
    path = pathlib.Path(path)
    return path.with_name(f".{path.name}{TEMP_MARKER}{os.getpid()}")


def _fsync_folder(folder: pathlib.Path) -> None:
    # The rename itself must reach the disk, not only the file's bytes.
    with contextlib.suppress(OSError):
        descriptor = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)


@contextlib.contextmanager
def atomic_write(path: str | pathlib.Path, mode: str = "wb") -> Iterator[IO]:
    """
    Open a temporary file next to ``path``; on success flush, fsync and ``os.replace`` it onto ``path``.

    A kill at any moment leaves either the old complete file or the new complete one at ``path``, never a
    partial one; on an exception the temporary file is removed and ``path`` is untouched. Temporary files of
    ``path`` that killed writers left behind are removed first (see :func:`remove_stale_temp_files_of`).

    :param path: Final path (its folder is created if needed).
    :param mode: ``"wb"`` or ``"w"`` (text, UTF-8).
    :return: Context manager yielding the open temporary file.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_write: mode must be 'wb' or 'w', got {mode!r}")
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temp_files_of(path)
    temp = temp_path_for(path)
    try:
        with open(temp, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        os.replace(temp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            temp.unlink()
        raise
    _fsync_folder(path.parent)


def write_text_atomic(path: str | pathlib.Path, text: str) -> None:
    """
    Write a text file atomically (see :func:`atomic_write`).

    :param path: Final path.
    :param text: Content.
    """
    with atomic_write(path, "w") as file:
        file.write(text)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    if pid <= 0:
        return False  # no writer has such a pid (and kill(0) would signal this process group)
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temp_files(folder: str | pathlib.Path) -> list[pathlib.Path]:
    """
    Delete the temporary files that writers killed mid-write left in ``folder`` (not recursive).

    Files of a writer that is still alive are kept.

    :param folder: Folder to clean.
    :return: The removed paths.
    """
    folder = pathlib.Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for entry in folder.iterdir():
        match = _TEMP_PATTERN.match(entry.name)
        if match and entry.is_file() and not _pid_alive(int(match["pid"])):
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()
                removed.append(entry)
    return removed


def remove_stale_temp_files_of(path: str | pathlib.Path) -> list[pathlib.Path]:
    """
    Delete the temporary files of ``path`` (``.<name>.tmp-<pid>``) whose writer process is dead.

    Only this file's: other files of the folder may be written right now by processes of another machine
    sharing it, whose pids mean nothing here.

    :param path: Final path of a file.
    :return: The removed paths.
    """
    path = pathlib.Path(path)
    removed = []
    for name in glob.glob(f"{glob.escape(str(path.parent / f'.{path.name}'))}{TEMP_MARKER}*"):
        entry = pathlib.Path(name)
        match = _TEMP_PATTERN.match(entry.name)
        if match and match["name"] == path.name and entry.is_file() and not _pid_alive(int(match["pid"])):
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()
                removed.append(entry)
    return removed


def resolve_save_path(path: str | pathlib.Path, suffix: str) -> pathlib.Path:
    """
    :param path: Path given to a ``save*`` method.
    :param suffix: Suffix SB3 adds when the path has none (``"zip"``, ``"pkl"``).
    :return: The path SB3 would write.
    """
    path = pathlib.Path(path)
    return path if path.suffix else path.with_suffix(f".{suffix}")


def check_zip_file(path: str | pathlib.Path) -> None:
    """
    Raise :class:`CorruptFileError` naming ``path`` when it is not a complete zip archive.

    SB3 itself reports a truncated model zip as "No data found in the saved file" or "wasn't a zip-file".

    :param path: A model archive written by ``model.save()``.
    """
    import zipfile

    path = pathlib.Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.is_file():
        return  # SB3 raises its own FileNotFoundError
    try:
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip()
            names = archive.namelist()
    except (zipfile.BadZipFile, EOFError, OSError) as exc:
        raise CorruptFileError(
            f"{path} is corrupt or truncated ({path.stat().st_size} bytes; {exc}); it was probably written by a "
            "process that was killed: use an earlier checkpoint"
        ) from exc
    if damaged is not None or "data" not in names:
        raise CorruptFileError(f"{path} is corrupt or truncated (damaged member {damaged!r}, members {names})")


def load_pickle(path: str | pathlib.Path) -> object:
    """
    Unpickle a file (a replay buffer, ...), raising :class:`CorruptFileError` naming it when it is damaged.

    :param path: Path of the pickle (SB3's ``.pkl`` suffix is tried when it has none).
    :return: The object.
    """
    import pickle

    from stable_baselines3.common.save_util import load_from_pkl

    try:
        return load_from_pkl(path)
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, TypeError, ValueError) as exc:
        size = pathlib.Path(path).stat().st_size if pathlib.Path(path).is_file() else "?"
        raise CorruptFileError(
            f"{path} is corrupt or truncated ({size} bytes; {type(exc).__name__}: {exc}); it was probably written by "
            "a process that was killed: delete it or use an earlier checkpoint"
        ) from exc
