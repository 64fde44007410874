"""Named experiment configurations of the results grid (paper Fig. 5-8 and the headline).

Each configuration is a function of the seed that builds the model and the callbacks to run before
learning (e.g. the PD-expert pre-fill). Budgets count environment steps *including* offline steps.
"""

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
from sb3_contrib import TQC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.her import HerReplayBuffer

from sb3_qtopt import EnergyDynamicBuffer, HerHggReplayBuffer, HGGCallback, HGGGoalWrapper, QTOpt, SeededResetWrapper
from sb3_qtopt.common.envs import ensure_env_registered


@dataclass
class Experiment:
    """
    One configuration of the grid.

    :param env_id: Environment id.
    :param budget: Environment steps in total, offline steps included.
    :param algo: ``"qtopt"`` or ``"tqc"``.
    :param buffer: ``"her"`` (SB3 HER), ``"normal"`` (HerHggReplayBuffer holding offline + online data)
        or ``"dynamic"`` (EnergyDynamicBuffer).
    :param hgg: Use Hindsight Goal Generation.
    :param offline_steps: PD-expert offline steps (0: online only).
    :param offline_mode: PD data mixture preset.
    :param eval_freq: Online environment steps between evaluations.
    :param model_kwargs: Extra keyword arguments of the algorithm.
    :param buffer_kwargs: Extra keyword arguments of the replay buffer.
    :param description: What the configuration stands for in the paper.
    :param same_run_as: Another configuration that differs only in its budget (and so in the buffer's
        capacity, which matters only once the buffer is full): its runs, cut at this budget, count as
        runs of this one in the report, so the grid does not train the same thing twice.
    :param distributed: Train through ``sb3_qtopt.distributed.learn`` with these arguments (``n_collectors``,
        ``n_bellman_updaters``, options); ``None``: ``model.learn``.
    """

    env_id: str
    budget: int
    algo: str = "qtopt"
    buffer: str = "dynamic"
    hgg: bool = False
    offline_steps: int = 30_000
    offline_mode: str = "paper"
    eval_freq: int = 5_000
    model_kwargs: dict[str, Any] = field(default_factory=dict)
    buffer_kwargs: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    same_run_as: str | None = None
    distributed: dict[str, Any] | None = None


QTOPT_KWARGS: dict[str, Any] = dict(
    learning_rate=1e-3,
    batch_size=256,
    gamma=0.95,
    # Faster targets than QT-Opt's defaults: with tau=0.005, a lagged copy every 1000 steps and a minimum
    # over all four heads, PickAndPlace values sank below the -1/(1-gamma) floor (runs "*_v0_*").
    tau=0.05,
    lagged_target_interval=200,
    target_bounds=(-1 / (1 - 0.95), 0.0),
    learning_starts=1_000,
    exploration_epsilon=0.2,
    policy_kwargs=dict(net_arch=[256, 256]),
)
PRETRAIN_GRADIENT_STEPS = 5_000
# sb3-contrib's zoo HER defaults use batch 2048 and 3x512 nets: far too slow on 2 CPU cores, so the
# baseline keeps the zoo's gamma/tau/lr/HER settings with the same network and batch as QTOpt.
TQC_KWARGS: dict[str, Any] = dict(
    learning_rate=1e-3,
    batch_size=256,
    gamma=0.95,
    tau=0.05,
    learning_starts=1_000,
    policy_kwargs=dict(net_arch=[256, 256], n_critics=2),
)
DYNAMIC_KWARGS: dict[str, Any] = dict(energy_sampling_prob=0.25, clip_energy=0.5, offline_sample_ratio=0.2)

# Issue 13's v3 (with the buffer's relabel_dones=True): act on the mean of the Q-heads.
V3_MODEL_KWARGS: dict[str, Any] = dict(policy_kwargs=dict(net_arch=[256, 256], action_heads="mean"))
# v3 with the critics' inputs (observation and goals) normalised by their running mean/std, clipped at 5 (the
# zoo's PandaPickAndPlace-v3 and PandaPush-v3 entries).
V5_MODEL_KWARGS: dict[str, Any] = dict(policy_kwargs={**V3_MODEL_KWARGS["policy_kwargs"], "normalize_observations": True})
# v5 acting on Q(s, a) - 0.2 |a|^2 (the zoo's PandaPush-v3 and PandaPickAndPlace-v3 entries: v18 / v19).
V18_MODEL_KWARGS: dict[str, Any] = dict(policy_kwargs={**V5_MODEL_KWARGS["policy_kwargs"], "action_penalty": 0.2})
# v3 acting with a wider CEM search (the zoo's PandaPickAndPlace-v3 entry until v5).
V8_MODEL_KWARGS: dict[str, Any] = dict(
    policy_kwargs=dict(net_arch=[256, 256], action_heads="mean", cem_samples=256, cem_elites=10, cem_iterations=3)
)

# v8 with a wider Bellman-target search: 32 samples, 4 elites, 2 iterations instead of 16 / 4 / 1.
V13_MODEL_KWARGS: dict[str, Any] = dict(
    policy_kwargs={**V8_MODEL_KWARGS["policy_kwargs"], "target_cem_samples": 32, "target_cem_iterations": 2}
)

# v8 with one acting snapshot of the online critic, taken every 5k gradient steps.
V11_POLICY_KWARGS: dict[str, Any] = {
    **V8_MODEL_KWARGS["policy_kwargs"],
    "acting_snapshots": 1,
    "acting_snapshot_interval": 5000,
}


def linear_decay(start: float, end: float) -> Callable[[float], float]:
    """
    Learning-rate schedule from ``start`` to ``end`` over the run (SB3 passes the progress remaining, 1 -> 0).

    :param start: Value at the start of learning.
    :param end: Value at the end.
    :return: The schedule.
    """
    return lambda progress_remaining: end + (start - end) * progress_remaining


def relabelled(env_id: str, budget: int, model_kwargs: dict[str, Any], description: str, **fields: Any) -> "Experiment":
    """
    A normal-buffer configuration with terminal relabelled successes (``relabel_dones=True``), issue 13's base.

    :param env_id: Environment id.
    :param budget: Environment steps in total, offline steps included.
    :param model_kwargs: Extra keyword arguments of QTOpt.
    :param description: What the configuration stands for.
    :param fields: Other fields of :class:`Experiment`.
    :return: The configuration.
    """
    return Experiment(
        env_id,
        budget,
        buffer="normal",
        buffer_kwargs=dict(relabel_dones=True),
        model_kwargs=model_kwargs,
        description=description,
        **fields,
    )


def utd2_distributed(env_id: str, model_kwargs: dict[str, Any], description: str) -> "Experiment":
    """
    A :func:`relabelled` configuration with 2 gradient steps per env step, trained through ``distributed.learn``
    (1 collector + 1 Bellman updater), so that it costs about the wall time of a synchronous run on one core.

    :param env_id: Environment id.
    :param model_kwargs: Extra keyword arguments of QTOpt (``gradient_steps`` is set to 2).
    :param description: What the configuration stands for.
    :return: The configuration.
    """
    return relabelled(
        env_id,
        BUDGET,
        {**model_kwargs, "gradient_steps": 2},
        description,
        distributed=dict(n_collectors=1, n_bellman_updaters=1),
    )


PICK = "PandaPickAndPlace-v3"
PUSH = "PandaPush-v3"
FETCH_PICK = "FetchPickAndPlace-v4"
FETCH_PUSH = "FetchPush-v4"
BUDGET = 150_000
ABLATION_BUDGET = 60_000

EXPERIMENTS: dict[str, Experiment] = {
    "pickplace_full_her": Experiment(PICK, BUDGET, description="headline: PD 30k + dynamic buffer + HER + EBP"),
    "pickplace_full_hgg": Experiment(PICK, BUDGET, hgg=True, description="headline: PD 30k + dynamic buffer + HGG + EBP"),
    "pickplace_full_her_conservative": Experiment(
        PICK,
        BUDGET,
        model_kwargs=dict(conservative_weight=0.1, conservative_samples=4),
        description="headline + conservative penalty 0.1",
    ),
    "pickplace_normal_her": Experiment(
        PICK, BUDGET, buffer="normal", description="headline with a normal buffer: offline data kept, sampled uniformly"
    ),
    "pickplace_tqc_her": Experiment(PICK, BUDGET, algo="tqc", buffer="her", offline_steps=0, description="TQC + HER"),
    # Issue 13 candidates (learning quality): each adds levers to the normal-buffer headline.
    "pickplace_v1_relabel_ln": Experiment(
        PICK,
        BUDGET,
        buffer="normal",
        buffer_kwargs=dict(relabel_dones=True),
        model_kwargs=dict(policy_kwargs=dict(net_arch=[256, 256], layer_norm=True)),
        description="normal buffer + terminal relabelled successes + LayerNorm critics",
    ),
    "pickplace_v2_relabel": Experiment(
        PICK,
        BUDGET,
        buffer="normal",
        buffer_kwargs=dict(relabel_dones=True),
        description="normal buffer + terminal relabelled successes",
    ),
    "pickplace_v3_relabel_mean_heads": relabelled(
        PICK,
        BUDGET,
        V3_MODEL_KWARGS,
        "normal buffer + terminal relabelled successes + acting on the mean of the Q-heads",
        same_run_as="pickplace_v3_300k",
    ),
    # The same run continued to 300k env steps; its runs cut at 150k count as runs of the above.
    "pickplace_v3_300k": relabelled(PICK, 2 * BUDGET, V3_MODEL_KWARGS, "v3 recipe run to 300k env steps"),
    "pickplace_v4_lr_decay": relabelled(
        PICK,
        BUDGET,
        {**V3_MODEL_KWARGS, "learning_rate": linear_decay(1e-3, 1e-4)},
        "v3 + learning rate decayed linearly from 1e-3 to 1e-4 (against late-run policy churn)",
    ),
    "pickplace_v5_obs_norm": relabelled(
        PICK,
        BUDGET,
        V5_MODEL_KWARGS,
        "v3 + running mean/std normalisation of observations and goals (clip 5, as the HER reference)",
        same_run_as="pickplace_v5_300k",
    ),
    # The same run continued to 300k env steps; its runs cut at 150k count as runs of the above.
    "pickplace_v5_300k": relabelled(PICK, 2 * BUDGET, V5_MODEL_KWARGS, "v5 recipe run to 300k env steps"),
    # Twice the gradient steps per env step; through distributed.learn (1 collector + 1 updater) its wall time on
    # 2 cores is about a synchronous v3 run's on one (docs/lab/distributed.md, run 8: 2.1x the env steps/s).
    "pickplace_v6_utd2_distributed": utd2_distributed(
        PICK, V3_MODEL_KWARGS, "v3 with 2 gradient steps per env step, distributed (1 collector + 1 updater)"
    ),
    # RLPD's symmetric sampling (Ball et al., 2023): half of every batch from the offline data, all run long (the
    # normal buffer's share falls from 100% to 20% as online data comes in). No energy prioritisation, no retirement.
    "pickplace_v7_symmetric": Experiment(
        PICK,
        BUDGET,
        buffer="dynamic",
        buffer_kwargs=dict(dynamic=False, energy_sampling_prob=0.0, offline_sample_ratio=0.5, relabel_dones=True),
        model_kwargs=V3_MODEL_KWARGS,
        description="v3 with half of every batch from the offline data all run (RLPD's symmetric sampling)",
    ),
    # A wider acting search (4x the samples, 3 iterations): re-evaluating trained v3-style models with it raised
    # their success by 0.02-0.09 (benchmarks/acting_cem.py, README); here it acts so from the first step on.
    "pickplace_v8_acting_cem": relabelled(
        PICK,
        BUDGET,
        V8_MODEL_KWARGS,
        "v3 acting with a wider CEM search (256 samples, 10 elites, 3 iterations instead of 64 / 6 / 2)",
    ),
    # HER-compatible n-step returns (issue 13's lever list): 3 rewards of the episode under the sample's own goal,
    # cut at the first success; the rest of v8 unchanged.
    "pickplace_v9_n_step3": relabelled(
        PICK,
        BUDGET,
        {**V8_MODEL_KWARGS, "n_steps": 3},
        "v8 with 3-step returns (relabelled goals scored at every step of the window)",
    ),
    # The two levers that moved PickAndPlace, together: v8's acting search and v6's 2 gradient steps per env step.
    "pickplace_v10_utd2_acting_cem": utd2_distributed(
        PICK, V8_MODEL_KWARGS, "v8 with 2 gradient steps per env step, distributed (1 collector + 1 updater)"
    ),
    # Act on the mean Q of the online critic and its copy from 5k gradient steps before (a snapshot ensemble):
    # trained v3/v8 models acted so on their two newest checkpoints gained 0.03-0.07 on PickAndPlace
    # (benchmarks/acting_snapshots.py, README); here it acts so from the first snapshot on.
    "pickplace_v11_acting_snapshots": relabelled(
        PICK,
        BUDGET,
        {"policy_kwargs": V11_POLICY_KWARGS},
        "v8 acting on the mean Q of the online critic and its snapshot from 5k gradient steps before",
    ),
    # The same snapshot, for deterministic actions only (evaluation): what the trained models were measured with;
    # data collection acts on the online critic as in v8.
    "pickplace_v12_eval_snapshots": relabelled(
        PICK,
        BUDGET,
        {"policy_kwargs": {**V11_POLICY_KWARGS, "explore_with_snapshots": False}},
        "v8 evaluated on the mean Q of the online critic and its snapshot from 5k gradient steps before",
    ),
    # A wider target search: on trained critics the 16 x 4 x 1 search falls short of the converged TD target, most
    # with the grip at the object (benchmarks/target_cem.py, README); 32 x 4 x 2 closes about half of that gap and
    # scores 65 actions per next state instead of 17.
    "pickplace_v13_target_cem": relabelled(
        PICK,
        BUDGET,
        V13_MODEL_KWARGS,
        "v8 with a wider target search (32 samples, 4 elites, 2 iterations instead of 16 / 4 / 1)",
    ),
    # The two levers that moved PickAndPlace, together: v5's normalised critic inputs and v8's acting search.
    "pickplace_v14_obs_norm_acting_cem": relabelled(
        PICK,
        BUDGET,
        {"policy_kwargs": {**V8_MODEL_KWARGS["policy_kwargs"], "normalize_observations": True}},
        "v5 acting with v8's wider CEM search (256 / 10 / 3): observation/goal normalisation + the wider search",
    ),
    # v5 with 2 gradient steps per env step: v6 and v10 were far ahead early and ended on v3's and v8's plateau; v5
    # lifted the plateau, so the two together. Needs both cores of a 2-core machine (collector + updater).
    "pickplace_v15_obs_norm_utd2": utd2_distributed(
        PICK, V5_MODEL_KWARGS, "v5 with 2 gradient steps per env step, distributed (1 collector + 1 updater)"
    ),
    # Push's action penalty (push_v18_action_penalty) on PickAndPlace: one recipe for both tasks if it does no harm.
    "pickplace_v19_action_penalty": relabelled(
        PICK,
        BUDGET,
        V18_MODEL_KWARGS,
        "v5 acting on Q(s, a) - 0.2 |a|^2",
        same_run_as="pickplace_v19_300k",
    ),
    # The same run continued to 300k env steps; its runs cut at 150k count as runs of the above.
    "pickplace_v19_300k": relabelled(
        PICK,
        2 * BUDGET,
        V18_MODEL_KWARGS,
        "v19 recipe run to 300k env steps",
    ),
    # v13's recipe on Push, against v3's (the zoo's Push entry until v5).
    "push_v13_target_cem": relabelled(
        PUSH,
        BUDGET,
        V13_MODEL_KWARGS,
        "Push, v8 acting search + v13's wider target search (32 x 4 x 2)",
    ),
    # v5's observation/goal normalisation on Push (the zoo's Push entry), against v3's.
    "push_v5_obs_norm": relabelled(PUSH, BUDGET, V5_MODEL_KWARGS, "Push, v3 recipe + observation/goal normalisation"),
    # Push's v5 failures are early pushes that send the cube 0.2-0.8 m away (12 of 100 test episodes of seed 0 at
    # 150k): with gamma 0.95 a step nearer success 26 steps out (the PD expert's mean episode) is worth 0.26, with
    # 0.98 it is worth 0.59, so the argmax has more to go on far from the goal.
    "push_v16_gamma098": relabelled(
        PUSH,
        BUDGET,
        {**V5_MODEL_KWARGS, "gamma": 0.98, "target_bounds": (-1 / (1 - 0.98), 0.0)},
        "Push, v5 with gamma 0.98 (targets clipped to [-50, 0])",
    ),
    # v5 with the learning rate decayed linearly from 1e-3 to 1e-4, against late-run policy churn (v4 on v3).
    "push_v17_lr_decay": relabelled(
        PUSH,
        BUDGET,
        {**V5_MODEL_KWARGS, "learning_rate": linear_decay(1e-3, 1e-4)},
        "Push, v5 + learning rate decayed linearly from 1e-3 to 1e-4",
    ),
    # v5 acting on Q(s, a) - 0.2 |a|^2 from the first step: on v5's three trained Push models this penalty (chosen on
    # held-out episodes) took 0.88 / 0.90 / 0.90 to 0.98 / 0.92 / 0.96 on the test episodes (benchmarks/acting_cem.py).
    "push_v18_action_penalty": relabelled(
        PUSH,
        BUDGET,
        V18_MODEL_KWARGS,
        "Push, v5 acting on Q(s, a) - 0.2 |a|^2 (gentler pushes)",
        same_run_as="push_v18_300k",
    ),
    # The same run continued to 300k env steps; its runs cut at 150k count as runs of the above.
    "push_v18_300k": relabelled(PUSH, 2 * BUDGET, V18_MODEL_KWARGS, "Push, v18 recipe run to 300k env steps"),
    "push_v6_utd2_distributed": utd2_distributed(
        PUSH, V3_MODEL_KWARGS, "Push, v3 recipe, 2 gradient steps per env step, distributed"
    ),
    "push_v3_relabel_mean_heads": relabelled(PUSH, BUDGET, V3_MODEL_KWARGS, "Push with the v3 recipe"),
    # Issue 12's headline: the v3 recipe through distributed.learn, against its synchronous runs above.
    "pickplace_v3_distributed": relabelled(
        PICK,
        BUDGET,
        V3_MODEL_KWARGS,
        "v3 recipe through distributed.learn, 1 collector + 1 Bellman updater",
        distributed=dict(n_collectors=1, n_bellman_updaters=1),
    ),
    "push_full_her": Experiment(PUSH, BUDGET, description="PD 30k + dynamic buffer + HER + EBP"),
    "push_tqc_her": Experiment(PUSH, BUDGET, algo="tqc", buffer="her", offline_steps=0, description="TQC + HER"),
    # Fig. 5
    "fig5_online": Experiment(PICK, ABLATION_BUDGET, buffer="her", offline_steps=0, description="online-only QT-Opt"),
    "fig5_normal": Experiment(
        PICK,
        ABLATION_BUDGET,
        buffer="normal",
        description="normal buffer, offline + online",
        same_run_as="pickplace_normal_her",
    ),
    # Fig. 6
    "fig6_paper_mix": Experiment(
        PICK, ABLATION_BUDGET, description="dynamic, paper PD mixture", same_run_as="pickplace_full_her"
    ),
    "fig6_pd_episode": Experiment(PICK, ABLATION_BUDGET, offline_mode="pd_episode", description="dynamic, PD per episode"),
    "fig6_random": Experiment(PICK, ABLATION_BUDGET, offline_mode="random", description="dynamic, random bootstrap"),
    # Fig. 7
    "fig7_her_dynamic": Experiment(PICK, ABLATION_BUDGET, description="HER + dynamic", same_run_as="pickplace_full_her"),
    "fig7_hgg_dynamic": Experiment(PICK, ABLATION_BUDGET, hgg=True, description="HGG + dynamic"),
    "fig7_her_normal": Experiment(
        PICK, ABLATION_BUDGET, buffer="normal", description="HER + normal", same_run_as="fig5_normal"
    ),
    "fig7_hgg_normal": Experiment(PICK, ABLATION_BUDGET, buffer="normal", hgg=True, description="HGG + normal"),
    # The same configuration rerun after HGG moved from the buffer into HGGCallback (issue 15): must match the above.
    "fig7_hgg_normal_callback": Experiment(
        PICK, ABLATION_BUDGET, buffer="normal", hgg=True, description="HGG + normal, HGG as a callback"
    ),
    # Fig. 8
    "fig8_30k": Experiment(PICK, ABLATION_BUDGET, description="30k offline steps", same_run_as="pickplace_full_her"),
    "fig8_10k": Experiment(PICK, ABLATION_BUDGET, offline_steps=10_000, description="10k offline steps"),
    # gymnasium-robotics Fetch tasks (MuJoCo, docs/guide/fetch.md): the headline settings against TQC + HER
    "fetch_pickplace_full_her": Experiment(FETCH_PICK, BUDGET, description="Fetch: PD 30k + dynamic buffer + HER + EBP"),
    "fetch_pickplace_full_hgg": Experiment(
        FETCH_PICK, BUDGET, hgg=True, description="Fetch: PD 30k + dynamic buffer + HGG + EBP"
    ),
    "fetch_pickplace_tqc_her": Experiment(
        FETCH_PICK, BUDGET, algo="tqc", buffer="her", offline_steps=0, description="Fetch: TQC + HER"
    ),
    "fetch_push_full_her": Experiment(FETCH_PUSH, BUDGET, description="Fetch: PD 30k + dynamic buffer + HER + EBP"),
    "fetch_push_tqc_her": Experiment(
        FETCH_PUSH, BUDGET, algo="tqc", buffer="her", offline_steps=0, description="Fetch: TQC + HER"
    ),
    "fetch_reach_her": Experiment(
        "FetchReach-v4", 10_000, buffer="her", offline_steps=0, eval_freq=1_000, description="Fetch: online QT-Opt + HER"
    ),
}


def _check_shared_runs() -> None:
    """Fail at import if a ``same_run_as`` pair drifts apart in anything but the budget."""
    for name, experiment in EXPERIMENTS.items():
        if experiment.same_run_as is None:
            continue
        source = EXPERIMENTS[experiment.same_run_as]
        ignored = {"budget", "description", "same_run_as"}
        differing = [key for key in vars(experiment) if key not in ignored and vars(experiment)[key] != vars(source)[key]]
        if differing or source.budget < experiment.budget:
            raise ValueError(f"{name} cannot share the runs of {experiment.same_run_as}: differs in {differing or 'budget'}")


_check_shared_runs()

# Tiny runs for the runner's crash-safety tests (tests/test_run_crash_safety.py): run.py accepts them, but
# they stay out of the grid, ``--list`` and the report.
_TINY_KWARGS: dict[str, Any] = dict(batch_size=32, learning_starts=100, policy_kwargs=dict(net_arch=[16, 16]))
TEST_EXPERIMENTS: dict[str, Experiment] = {
    "test_tiny_reach": Experiment(
        "PandaReach-v3", 500, buffer="her", offline_steps=0, eval_freq=100, model_kwargs=_TINY_KWARGS, description="tests"
    ),
    "test_tiny_reach_tqc": Experiment(
        "PandaReach-v3",
        500,
        algo="tqc",
        buffer="her",
        offline_steps=0,
        eval_freq=100,
        model_kwargs={**_TINY_KWARGS, "policy_kwargs": dict(net_arch=[16, 16], n_critics=2)},
        description="tests",
    ),
    "test_tiny_reach_distributed": Experiment(
        "PandaReach-v3",
        500,
        buffer="normal",
        offline_steps=0,
        eval_freq=100,
        model_kwargs=_TINY_KWARGS,
        description="tests",
        distributed=dict(n_collectors=1, n_bellman_updaters=1, ray_init_kwargs=dict(log_to_driver=False)),
    ),
}


def eval_seed(seed: int) -> int:
    """
    :param seed: Seed of the run.
    :return: Seed of the run's first test episode (test episodes ``k`` use ``eval_seed(seed) + k``).
    """
    return 100_000 + 1_000 * seed


def parse_search(text: str) -> tuple[int, int, int]:
    """
    :param text: An acting CEM search written ``SAMPLESxELITESxITERATIONS``, e.g. ``"256x10x3"``.
    :return: ``(cem_samples, cem_elites, cem_iterations)``.
    """
    samples, elites, iterations = (int(part) for part in text.split("x"))
    return samples, elites, iterations


def load_trained(path: str, env_id: str) -> QTOpt:
    """
    :param path: A saved QTOpt model (a checkpoint's ``model.zip``).
    :param env_id: Its environment id (SB3 needs an env to load a model whose replay buffer is a HerReplayBuffer).
    :return: The model, on the CPU.
    """
    ensure_env_registered(env_id)  # panda-gym or gymnasium-robotics
    return QTOpt.load(path, env=make_vec_env(env_id, n_envs=1), device="cpu")


def _seeded_hgg_env(env: gym.Env) -> gym.Env:
    return HGGGoalWrapper(SeededResetWrapper(env))


def build(experiment: Experiment, seed: int) -> tuple[BaseAlgorithm, list[BaseCallback]]:
    """
    Build the model and its pre-learning callbacks for one run.

    :param experiment: The configuration.
    :param seed: Random seed of the run.
    :return: The model and the callbacks to pass to ``learn()``.
    """
    from sb3_qtopt import OfflinePretrainCallback, PDExpertCallback

    ensure_env_registered(experiment.env_id)  # panda-gym or gymnasium-robotics, imported where needed
    wrapper = _seeded_hgg_env if experiment.hgg else SeededResetWrapper
    env = make_vec_env(experiment.env_id, n_envs=1, seed=seed, wrapper_class=wrapper)
    buffer_size = experiment.budget + 1_000
    if experiment.buffer == "her":
        buffer_class: type = HerReplayBuffer
        buffer_kwargs: dict[str, Any] = {}
    elif experiment.buffer == "normal":
        buffer_class, buffer_kwargs = HerHggReplayBuffer, {}
    else:
        buffer_class, buffer_kwargs = EnergyDynamicBuffer, dict(DYNAMIC_KWARGS)
    buffer_kwargs = {"n_sampled_goal": 4, "goal_selection_strategy": "future", **buffer_kwargs, **experiment.buffer_kwargs}

    algo_class: Callable[..., BaseAlgorithm]
    algo_class, kwargs = (QTOpt, QTOPT_KWARGS) if experiment.algo == "qtopt" else (TQC, TQC_KWARGS)
    model = algo_class(
        "MultiInputPolicy",
        env,
        buffer_size=buffer_size,
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs=buffer_kwargs,
        seed=seed,
        **{**kwargs, **experiment.model_kwargs},
    )
    callbacks: list[BaseCallback] = []
    if experiment.offline_steps > 0:
        callbacks.append(PDExpertCallback(n_offline_steps=experiment.offline_steps, mode=experiment.offline_mode, seed=seed))
    # After the PD data (its episodes join the pool), before pre-training: the first goals are chosen as before.
    if experiment.hgg:
        callbacks.append(HGGCallback())
    if experiment.offline_steps > 0 and experiment.algo == "qtopt":
        callbacks.append(OfflinePretrainCallback(PRETRAIN_GRADIENT_STEPS))
    return model, callbacks
