"""The library's layout: no import loop between the sb3_qtopt folders, and no integration code inside the library."""

import ast
import itertools
import json
import re
import subprocess
import sys
from pathlib import Path

import sb3_qtopt

PACKAGE = Path(sb3_qtopt.__file__).parent


def folder_imports() -> dict[str, dict[str, str]]:
    """
    Folder-level import graph of sb3_qtopt: every ``import`` anywhere in a module (top level or in a function).

    :return: folder -> {imported folder: first file that imports it}.
    """
    graph: dict[str, dict[str, str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).parts
        if len(parts) < 2:  # sb3_qtopt/__init__.py and the top-level modules gather the folders' public names
            continue
        folder = parts[0]
        edges = graph.setdefault(folder, {})
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                target = name.split(".")
                if target[0] == "sb3_qtopt" and len(target) > 1 and target[1] != folder:
                    edges.setdefault(target[1], str(path.relative_to(PACKAGE)))
    return graph


def find_cycle(graph: dict[str, dict[str, str]]) -> list[str] | None:
    """A cycle of the graph as the list of its folders (the first one again at the end), or ``None``."""
    state: dict[str, str] = {}

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = "open"
        for target in graph.get(node, {}):
            if state.get(target) == "open":
                return [*path[path.index(target) :], target]
            if target not in state:
                cycle = visit(target, [*path, target])
                if cycle:
                    return cycle
        state[node] = "done"
        return None

    for start in sorted(graph):
        if start not in state:
            cycle = visit(start, [start])
            if cycle:
                return cycle
    return None


def test_the_graph_and_the_cycle_finder_see_the_known_edges():
    graph = folder_imports()
    # offline/ rolls out the PD controllers of experts/; qtopt/ builds its default buffer from buffers/
    assert "experts" in graph["offline"] and "buffers" in graph["qtopt"] and "offline" not in graph["experts"]
    assert find_cycle({"a": {"b": ""}, "b": {"c": ""}, "c": {"a": ""}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b": ""}, "b": {}}) is None


def test_no_import_loop_between_folders():
    graph = folder_imports()
    two_way = sorted(
        (source, target) for source, targets in graph.items() for target in targets if source in graph.get(target, {})
    )
    assert not two_way, [(s, graph[s][t], t, graph[t][s]) for s, t in two_way]
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(f"{a} ({graph[a][b]})" for a, b in itertools.pairwise(cycle))


def test_the_distributed_package_does_not_import_the_zoo():
    # zoo_plugin._hook is imported at every interpreter start (the .pth hook): only modules imported after count
    code = (
        "import sys, json; before = set(sys.modules)\n"
        "import sb3_qtopt.distributed, sb3_qtopt.distributed.run, sb3_qtopt.distributed.train\n"
        "print(json.dumps(sorted(m for m in set(sys.modules) - before if m.split('.')[0] in ('zoo_plugin', 'rl_zoo3'))))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert json.loads(result.stdout.strip().splitlines()[-1]) == []


def option_flags(help_text: str) -> set[str]:
    """Every flag an argparse help lists in its options sections (``-h, --help``: both)."""
    flags = set()
    for line in help_text.splitlines():
        if line.startswith("  -"):
            flags.update(re.findall(r"(?:^|, )(--?[\w-]+)", line.strip().split("  ")[0]))
    return flags


def test_distributed_train_help_lists_its_own_and_every_rl_zoo3_train_flag():
    def help_of(module: str) -> str:
        command = [sys.executable, "-m", module, "--help"]
        return subprocess.run(command, capture_output=True, text=True, timeout=300, check=True).stdout

    zoo_flags = option_flags(help_of("rl_zoo3.train"))
    flags = option_flags(help_of("sb3_qtopt.distributed.train"))
    assert {"--eval-freq", "-n", "--n-timesteps", "-params", "--save-freq", "-f"} <= zoo_flags
    own = {"--n-collectors", "--n-bellman-updaters", "--envs-per-collector", "--ray-address", "--conf"}
    assert own <= flags and zoo_flags <= flags, sorted(zoo_flags - flags)
