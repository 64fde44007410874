"""Turn ``benchmarks/results/<config>/<seed>.csv`` into learning-curve PNGs and a markdown table.

For each figure group, one PNG with two panels: success rate against environment steps (offline steps
included) and against wall-clock time; lines are the mean over seeds with a 95% t-interval.
A configuration declared ``same_run_as`` another (``configs.py``) also counts that configuration's
seeds, cut at its own budget.

Example::

    python benchmarks/report.py                  # writes benchmarks/results/*.png and results.md
    python benchmarks/report.py --finished-only  # leaves out runs still in progress (for a commit)
"""

import argparse
import csv
import sys
import warnings
from pathlib import Path

import numpy as np
from scipy import stats

RESULTS = Path(__file__).parent / "results"
GROUPS = {
    # The Results page (docs/results.md): the shipped recipes, the paper's method and TQC + HER.
    "results_pickplace": [
        "pickplace_recipe",
        "pickplace_full_her",
        "pickplace_normal_her",
        "pickplace_full_hgg",
        "pickplace_tqc_her",
    ],
    "results_push": ["push_recipe", "push_full_her", "push_tqc_her"],
    "headline_pickplace": [
        "pickplace_recipe",
        "pickplace_full_her",
        "pickplace_full_hgg",
        "pickplace_full_hgg_v0_unscaled_value",
        "pickplace_normal_her",
        "pickplace_v3_relabel_mean_heads",
        "pickplace_v8_acting_cem",
        "pickplace_v5_obs_norm",
        "pickplace_tqc_her",
    ],
    "headline_push": [
        "push_full_her",
        "push_recipe",
        "push_v5_obs_norm",
        "push_v3_relabel_mean_heads",
        "push_tqc_her",
    ],
    # First attempts: minimum over all four target heads (+ conservative penalty 0.1), tau 0.005 or 0.05.
    "pickplace_target_fix": [
        "pickplace_full_her",
        "pickplace_full_her_v0_min_over_4_heads",
        "pickplace_full_her_v0_fast_targets",
    ],
    "fig5": ["fig5_online", "fig5_normal"],
    "fig6": ["fig6_paper_mix", "fig6_pd_episode", "fig6_random"],
    "fig7": ["fig7_her_dynamic", "fig7_hgg_dynamic", "fig7_her_normal", "fig7_hgg_normal"],
    # Issue 13: candidate levers on the normal-buffer headline.
    "pickplace_candidates": [
        "pickplace_normal_her",
        "pickplace_v2_relabel",
        "pickplace_v3_relabel_mean_heads",
        "pickplace_v4_lr_decay",
        "pickplace_v5_obs_norm",
        "pickplace_v6_utd2_distributed",
        "pickplace_v7_symmetric",
        "pickplace_v8_acting_cem",
        "pickplace_v9_n_step3",
        "pickplace_v10_utd2_acting_cem",
        "pickplace_v13_target_cem",
        "pickplace_v14_obs_norm_acting_cem",
        "pickplace_v15_obs_norm_utd2",
        "pickplace_recipe",
    ],
    # Issue 16: gymnasium-robotics Fetch tasks, the paper's full method against TQC + HER.
    "headline_fetch_pickplace": ["fetch_pickplace_full_her", "fetch_pickplace_full_hgg", "fetch_pickplace_tqc_her"],
    "headline_fetch_push": ["fetch_push_full_her", "fetch_push_tqc_her"],
    "push_candidates": [
        "push_full_her",
        "push_v3_relabel_mean_heads",
        "push_v5_obs_norm",
        "push_v6_utd2_distributed",
        "push_v13_target_cem",
        "push_v16_gamma098",
        "push_v17_lr_decay",
        "push_recipe",
        "push_tqc_her",
    ],
    "pickplace_300k": ["pickplace_recipe_300k", "pickplace_v5_300k", "pickplace_v3_300k", "pickplace_normal_her"],
    "push_300k": ["push_recipe_300k", "push_v5_obs_norm"],
    # Issue 12: the same recipe through distributed.learn (1 collector + 1 updater) and through model.learn.
    "pickplace_distributed": ["pickplace_distributed", "pickplace_v3_relabel_mean_heads"],
    "fig8": ["fig8_30k", "fig8_10k"],
    # HGG before and after its value term was put in distance units (hgg_value_in_distance_units).
    "hgg_value_scale": [
        "fig7_hgg_dynamic",
        "fig7_hgg_dynamic_v0_unscaled_value",
        "fig7_hgg_normal_v0_unscaled_value",
        "fig7_her_dynamic",
    ],
}


# The paper's ablation claims, as (figure, claim, configuration said to be better, the one said to be worse).
CLAIMS = [
    ("5", "offline + online data (normal buffer) beat online only", "fig5_normal", "fig5_online"),
    ("5", "offline + online data (dynamic buffer) beat online only", "fig6_paper_mix", "fig5_online"),
    ("5-7", "the dynamic buffer beats a normal buffer", "fig7_her_dynamic", "fig7_her_normal"),
    ("6", "the paper's PD mixture beats PD per episode", "fig6_paper_mix", "fig6_pd_episode"),
    ("6", "the paper's PD mixture beats random bootstrap data", "fig6_paper_mix", "fig6_random"),
    ("7", "HGG beats HER (dynamic buffer)", "fig7_hgg_dynamic", "fig7_her_dynamic"),
    ("7", "HGG beats HER (normal buffer)", "fig7_hgg_normal", "fig7_her_normal"),
    ("8", "30k offline steps beat 10k", "fig8_30k", "fig8_10k"),
    (
        "7",
        "HGG with values in distance units beats the unscaled HGG",
        "fig7_hgg_dynamic",
        "fig7_hgg_dynamic_v0_unscaled_value",
    ),
    ("headline", "QT-Opt full method beats TQC + HER (PickAndPlace)", "pickplace_full_her", "pickplace_tqc_her"),
    ("headline", "QT-Opt full method beats TQC + HER (Push)", "push_full_her", "push_tqc_her"),
    ("headline", "the dynamic buffer beats a normal buffer at 150k", "pickplace_full_her", "pickplace_normal_her"),
    ("headline", "HGG beats HER at 150k (dynamic buffer, full method)", "pickplace_full_hgg", "pickplace_full_her"),
    ("Fetch", "QT-Opt full method beats TQC + HER (FetchPickAndPlace)", "fetch_pickplace_full_her", "fetch_pickplace_tqc_her"),
    ("Fetch", "QT-Opt full method beats TQC + HER (FetchPush)", "fetch_push_full_her", "fetch_push_tqc_her"),
]
# Issue 13's levers, as (lever, candidate configuration, the configuration it changes): README's ablation table.
ABLATIONS = [
    ("relabelled successes terminal (relabel_dones)", "pickplace_v2_relabel", "pickplace_normal_her"),
    ("relabel_dones + act on the mean of the Q-heads", "pickplace_v3_relabel_mean_heads", "pickplace_normal_her"),
    ("v3 + learning rate 1e-3 -> 1e-4 linearly", "pickplace_v4_lr_decay", "pickplace_v3_relabel_mean_heads"),
    ("v3 + observation/goal normalisation", "pickplace_v5_obs_norm", "pickplace_v3_relabel_mean_heads"),
    ("v5 against v8, the zoo's entry before it", "pickplace_v5_obs_norm", "pickplace_v8_acting_cem"),
    ("v3 + 2 gradient steps per env step (both distributed)", "pickplace_v6_utd2_distributed", "pickplace_distributed"),
    ("v3 + half of each batch offline (symmetric sampling)", "pickplace_v7_symmetric", "pickplace_v3_relabel_mean_heads"),
    ("v3 acting with a wider CEM (256 x 10 x 3)", "pickplace_v8_acting_cem", "pickplace_v3_relabel_mean_heads"),
    ("v8 + 3-step returns", "pickplace_v9_n_step3", "pickplace_v8_acting_cem"),
    ("v8 + 2 gradient steps per env step (distributed)", "pickplace_v10_utd2_acting_cem", "pickplace_v8_acting_cem"),
    ("v8 + a wider target search (32 x 4 x 2)", "pickplace_v13_target_cem", "pickplace_v8_acting_cem"),
    ("v5 acting with v8's wider CEM (256 x 10 x 3)", "pickplace_v14_obs_norm_acting_cem", "pickplace_v5_obs_norm"),
    ("v5 + 2 gradient steps per env step (distributed)", "pickplace_v15_obs_norm_utd2", "pickplace_v5_obs_norm"),
    ("v5 acting on Q - 0.2 ‖a‖²", "pickplace_recipe", "pickplace_v5_obs_norm"),
    ("Push: v3 recipe against the paper's recipe", "push_v3_relabel_mean_heads", "push_full_her"),
    ("Push: v3 + observation/goal normalisation", "push_v5_obs_norm", "push_v3_relabel_mean_heads"),
    ("Push: v3 + 2 gradient steps per env step (distributed)", "push_v6_utd2_distributed", "push_v3_relabel_mean_heads"),
    ("Push: v13 recipe (v8 acting + 32 x 4 x 2 targets)", "push_v13_target_cem", "push_v3_relabel_mean_heads"),
    ("Push: v5 with gamma 0.98", "push_v16_gamma098", "push_v5_obs_norm"),
    ("Push: v5 + learning rate 1e-3 -> 1e-4 linearly", "push_v17_lr_decay", "push_v5_obs_norm"),
    ("Push: v5 acting on Q - 0.2 ‖a‖²", "push_recipe", "push_v5_obs_norm"),
]
# Success rate the brief asks the headline runs to reach.
TARGET_SUCCESS = 0.8
# Set by ``--finished-only``: runs still in progress are left out of every figure and table.
FINISHED_ONLY = False


def read_csvs(config: str) -> dict[int, dict[str, np.ndarray]]:
    """Read every seed's CSV of one result folder into arrays."""
    runs = {}
    for path in sorted((RESULTS / config).glob("*.csv")):
        if not path.stem.isdigit():  # not a runner's <seed>.csv (e.g. the offline probe's tables)
            continue
        rows = list(csv.DictReader(path.open()))
        if rows:
            runs[int(path.stem)] = {key: np.array([float(r[key] or "nan") for r in rows]) for key in rows[0]}
    return runs


def load_runs(config: str) -> dict[int, dict[str, np.ndarray]]:
    """
    Runs of a configuration to report: all of them, or with ``--finished-only`` the finished ones.

    A result folder whose configuration left ``configs.py`` (an earlier version, kept as a record) cannot
    be in progress, so its stopped runs are always reported.
    """
    return finished_runs(config) if FINISHED_ONLY and config in experiments() else all_runs(config)


def all_runs(config: str) -> dict[int, dict[str, np.ndarray]]:
    """
    Runs of a configuration: its own CSVs, plus the seeds of its ``same_run_as`` source (and that source's
    sources) cut at its budget.

    :param config: Configuration name (a result folder, which need not be in ``configs.py``).
    :return: Arrays per seed.
    """
    runs = read_csvs(config)
    experiment = shared_runs().get(config)
    if experiment is not None:
        for seed, run in all_runs(experiment.same_run_as).items():
            keep = run["env_steps"] <= experiment.budget
            if seed not in runs and keep.any():
                runs[seed] = {key: values[keep] for key, values in run.items()}
    return runs


def experiments() -> dict:
    """The runner's grid, ``configs.EXPERIMENTS`` (imported once)."""
    if not hasattr(experiments, "cache"):
        sys.path.insert(0, str(Path(__file__).parent))
        from configs import EXPERIMENTS

        experiments.cache = EXPERIMENTS
    return experiments.cache


def shared_runs() -> dict:
    """Configurations that borrow the runs of another."""
    return {name: experiment for name, experiment in experiments().items() if experiment.same_run_as}


def is_finished(config: str, seed: int, run: dict[str, np.ndarray]) -> bool:
    """A run is finished when the runner marked it done or, borrowed, when it reaches the budget."""
    experiment = shared_runs().get(config)
    if (RESULTS / config / f"{seed}.done").exists():
        return True
    return experiment is not None and run["env_steps"].max() >= experiment.budget


def mean_interval(values: np.ndarray) -> tuple[float, float]:
    """Mean and half-width of the 95% t-interval over seeds (0 for a single seed)."""
    mean = float(np.mean(values))
    if len(values) < 2:
        return mean, 0.0
    return mean, float(stats.t.ppf(0.975, len(values) - 1) * stats.sem(values))


def longest(runs: dict[int, dict[str, np.ndarray]]) -> dict[int, dict[str, np.ndarray]]:
    """The seeds that got furthest: a run still in progress would otherwise cut every curve to its length."""
    length = max(len(run["success_rate"]) for run in runs.values())
    return {seed: run for seed, run in runs.items() if len(run["success_rate"]) == length}


def aligned(runs: dict[int, dict[str, np.ndarray]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """Success rates of the seeds that got furthest (all with the same evaluation points) and their mean x."""
    runs = longest(runs)
    x = np.mean([run[key] for run in runs.values()], axis=0)
    y = np.array([run["success_rate"] for run in runs.values()])
    return x, y


def plot_group(name: str, configs: list[str]) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    present = {config: load_runs(config) for config in configs}
    present = {config: runs for config, runs in present.items() if runs}
    if len(present) < 2:
        return None  # a comparison needs two sides
    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    for config, runs in present.items():
        for axis, key, label in ((axes[0], "env_steps", "env steps (offline included)"), (axes[1], "wall_s", "wall s")):
            x, y = aligned(runs, key)
            mean = y.mean(axis=0)
            (line,) = axis.plot(x, mean, label=f"{config} (n={len(y)})")
            if len(y) > 1:
                half = stats.t.ppf(0.975, len(y) - 1) * stats.sem(y, axis=0)
                # In the line's colour: the band would otherwise take the next colour of the cycle.
                axis.fill_between(x, mean - half, mean + half, alpha=0.2, color=line.get_color())
            axis.set_xlabel(label)
            axis.set_ylabel("success rate (50 test episodes)")
            axis.set_ylim(-0.02, 1.02)
            axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    figure.suptitle(name)
    figure.tight_layout()
    path = RESULTS / f"{name}.png"
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def table() -> str:
    """Markdown table over the seeds that got furthest per configuration; shorter (running) seeds are only counted."""
    lines = [
        "| configuration | seeds | env steps | final success (mean ± 95% CI) | best success | wall time per run (s) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for config in sorted({p.name for p in RESULTS.iterdir() if p.is_dir()} | set(shared_runs())):
        reported = load_runs(config)
        if not reported:
            continue
        runs = longest(reported)
        finals = np.array([run["success_rate"][-1] for run in runs.values()])
        bests = np.array([run["success_rate"].max() for run in runs.values()])
        steps = [int(run["env_steps"][-1]) for run in runs.values()]
        walls = [run["wall_s"][-1] for run in runs.values()]
        mean, half = mean_interval(finals)
        done = sum(is_finished(config, seed, run) for seed, run in reported.items())
        shorter = len(reported) - len(runs)
        seeds = f"{len(runs)} ({done} finished{f', {shorter} shorter not in the mean' if shorter else ''})"
        lines.append(
            f"| {config} | {seeds} | {min(steps)}-{max(steps)} | {mean:.2f} ± {half:.2f} | "
            f"{bests.mean():.2f} | {np.mean(walls):.0f} |"
        )
    return "\n".join(lines)


def per_seed_table(configs: list[str]) -> str:
    """Finished runs seed by seed: final success, first evaluation at the target success, wall time."""
    lines = [
        f"| configuration | seed | env steps | final success | best success | first eval >= {TARGET_SUCCESS} "
        "(env steps / wall s) | wall s |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for config in configs:
        for seed, run in sorted(finished_runs(config).items()):
            reached = np.flatnonzero(run["success_rate"] >= TARGET_SUCCESS)
            first = "never"
            if len(reached):
                first = f"{int(run['env_steps'][reached[0]])} / {run['wall_s'][reached[0]]:.0f}"
            lines.append(
                f"| {config} | {seed} | {int(run['env_steps'][-1])} | {run['success_rate'][-1]:.2f} | "
                f"{run['success_rate'].max():.2f} | {first} | {run['wall_s'][-1]:.0f} |"
            )
    return "\n".join(lines)


def finished_runs(config: str) -> dict[int, dict[str, np.ndarray]]:
    """The finished runs of a configuration, by seed."""
    return {seed: run for seed, run in all_runs(config).items() if is_finished(config, seed, run)}


def final_successes(config: str) -> np.ndarray:
    """Final success rate of every finished run of a configuration."""
    return np.array([run["success_rate"][-1] for run in finished_runs(config).values()])


def claims_table() -> str:
    """The paper's ablation claims against our final success rates, with Welch's t-test over seeds."""
    lines = [
        "| figure | claim | better (per seed) | worse (per seed) | difference | Welch p (two-sided) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for figure, claim, better, worse in CLAIMS:
        high, low = final_successes(better), final_successes(worse)
        if len(high) == 0 or len(low) == 0:
            continue
        lines.append(
            f"| {figure} | {claim} | {better}: {per_seed(high)} | {worse}: {per_seed(low)} | "
            f"{high.mean() - low.mean():+.2f} | {welch_p(high, low)} |"
        )
    return "\n".join(lines)


def welch_p(high: np.ndarray, low: np.ndarray) -> str:
    """Two-sided p of Welch's t-test over seeds, as text."""
    if min(len(high), len(low)) < 2:
        return "needs 2 seeds per arm"
    with warnings.catch_warnings():  # identical per-seed values only make the test less precise
        warnings.simplefilter("ignore", RuntimeWarning)
        p_value = stats.ttest_ind(high, low, equal_var=False).pvalue
    return "< 0.001" if p_value < 0.001 else f"{p_value:.3f}"


def per_seed(values: np.ndarray) -> str:
    return " / ".join(f"{value:.2f}" for value in values)


def last_three_means(config: str) -> np.ndarray:
    """Mean of the last three evaluations of every finished run (the stability bar of issue 13)."""
    return np.array([run["success_rate"][-3:].mean() for run in finished_runs(config).values()])


def ablation_table() -> str:
    """Issue 13's levers against the configuration each changes: final success and last-three mean, Welch p."""
    lines = [
        "| lever | candidate: final (per seed) | base: final (per seed) | final diff, Welch p | "
        "last-3 mean: candidate vs base | last-3 diff, Welch p |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for lever, candidate, base in ABLATIONS:
        high, low = final_successes(candidate), final_successes(base)
        if len(high) == 0 or len(low) == 0:
            continue
        high3, low3 = last_three_means(candidate), last_three_means(base)
        lines.append(
            f"| {lever} | {candidate}: {per_seed(high)} | {base}: {per_seed(low)} | "
            f"{high.mean() - low.mean():+.2f}, p {welch_p(high, low)} | {per_seed(high3)} vs {per_seed(low3)} | "
            f"{high3.mean() - low3.mean():+.2f}, p {welch_p(high3, low3)} |"
        )
    return "\n".join(lines)


def main() -> None:
    global FINISHED_ONLY
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--finished-only", action="store_true", help="leave out runs still in progress")
    FINISHED_ONLY = parser.parse_args().finished_only
    images = [path for name, configs in GROUPS.items() if (path := plot_group(name, configs))]
    headline = GROUPS["headline_pickplace"] + GROUPS["headline_push"]
    markdown = (
        table()
        + "\n\nHeadline runs, seed by seed (finished runs):\n\n"
        + per_seed_table(headline)
        + "\n\nThe same recipe through distributed.learn and model.learn, seed by seed (finished runs):\n\n"
        + per_seed_table(GROUPS["pickplace_distributed"])
        + "\n\nFetch tasks, seed by seed (finished runs):\n\n"
        + per_seed_table(GROUPS["headline_fetch_pickplace"] + GROUPS["headline_fetch_push"])
        + "\n\nPaper claims (final success of finished runs):\n\n"
        + claims_table()
        + "\n\nLevers of the learning-quality work (finished runs):\n\n"
        + ablation_table()
    )
    (RESULTS / "results.md").write_text(markdown + "\n")
    print(markdown)
    for image in images:
        print(f"wrote {image}")


if __name__ == "__main__":
    main()
