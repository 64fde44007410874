"""``python -m sb3_qtopt.distributed.train --env ENV [...]``: rl-zoo3's ``train`` with ``distributed.learn``.

Options of this command (``--n-collectors``, ``--n-bellman-updaters``, ``--envs-per-collector``, ``--ray-address``,
``--conf``) come first, every other argument is ``rl_zoo3.train``'s; ``--help`` lists both. The rl-zoo3 glue is
:mod:`zoo_plugin.distributed_train`, imported only when the command runs: ``sb3_qtopt.distributed`` never imports
rl-zoo3.
"""


def main(argv: list[str] | None = None) -> None:
    """
    Run the command.

    :param argv: Command-line arguments (default: ``sys.argv[1:]``).
    """
    from zoo_plugin.distributed_train import main as zoo_main

    zoo_main(argv)


if __name__ == "__main__":
    main()
