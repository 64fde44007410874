"""Optional dependencies: the error that names the extra to install when one is missing."""


def is_missing(error: ImportError, package: str) -> bool:
    """
    Whether an ImportError says that ``package`` itself is not installed (not that something inside it failed).

    :param error: The error.
    :param package: Top-level name of the package (``"ray"``).
    :return: ``True`` if ``package`` or one of its submodules could not be found.
    """
    return isinstance(error, ModuleNotFoundError) and (error.name or "").split(".")[0] == package


def missing_extra(package: str, extra: str, feature: str) -> ImportError:
    """
    The error for a feature whose optional dependency is not installed.

    :param package: The missing package (``"ray"``).
    :param extra: The sb3-qtopt extra that installs it (``"distributed"``).
    :param feature: What needs it, for the message (``"sb3_qtopt.distributed"``).
    :return: The ImportError to raise.
    """
    return ImportError(f'{feature} needs {package}, which is not installed: pip install "sb3-qtopt[{extra}]"')
