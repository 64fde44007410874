"""Named experiment configurations of the results grid (paper Fig. 5-8 and the headline).

The recipes come from the zoo's hyperparameter files, their one home: a configuration that trains a shipped
recipe is built from its ``hyperparams/qtopt.yml`` or ``hyperparams/qtopt_paper.yml`` entry (:func:`from_recipe`),
and the ablations and levers of the grid change one recipe in a named way (:func:`with_levers`). What the zoo
cannot say is the benchmark's: the budget (and so the buffer's capacity), the seeds and the evaluation protocol
(``run.py``). Each configuration is a function of the seed that builds the model and the callbacks to run before
learning (e.g. the PD-expert pre-fill). Budgets count environment steps *including* offline steps.
"""

import dataclasses
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
from sb3_contrib import TQC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.her import HerReplayBuffer

from sb3_qtopt import EnergyDynamicBuffer, HerHggReplayBuffer, HGGCallback, HGGGoalWrapper, QTOpt, SeededResetWrapper
from sb3_qtopt.common.envs import ensure_env_registered
from sb3_qtopt.qtopt.qtopt import POLICY_ALIASES
from zoo_plugin.recipes import constructor_kwargs, named_specs, read_entry

PAPER_FILE = "qtopt_paper.yml"
ZOO_FILE = "qtopt.yml"
# Experiment.recipe of a configuration that takes QTOpt's defaults, as QTOpt("MultiInputPolicy", env) does.
ONE_LINER = "QTOpt's defaults"


@dataclass
class Experiment:
    """
    One configuration of the grid.

    :param env_id: Environment id.
    :param budget: Environment steps in total, offline steps included.
    :param algo: ``"qtopt"`` or ``"tqc"``.
    :param buffer: ``"her"`` (SB3 HER), ``"normal"`` (HerHggReplayBuffer holding offline + online data),
        ``"dynamic"`` (EnergyDynamicBuffer) or ``"default"`` (QTOpt's own choice, ``replay_buffer_class=None``).
    :param hgg: Use Hindsight Goal Generation.
    :param offline_steps: PD-expert offline steps (0: online only).
    :param offline_mode: PD data mixture preset.
    :param eval_freq: Online environment steps between evaluations.
    :param model_kwargs: Keyword arguments of the algorithm: all of them for a configuration built from a recipe,
        else the ones that differ from ``QTOPT_KWARGS`` / ``TQC_KWARGS``.
    :param buffer_kwargs: Keyword arguments of the replay buffer: all of them for a configuration built from a
        recipe, else the ones added to ``HER_KWARGS``.
    :param description: What the configuration stands for in the paper.
    :param same_run_as: Another configuration that differs only in its budget (and so in the buffer's
        capacity, which matters only once the buffer is full): its runs, cut at this budget, count as
        runs of this one in the report, so the grid does not train the same thing twice.
    :param distributed: Train through ``sb3_qtopt.distributed.learn`` with these arguments (``n_collectors``,
        ``n_bellman_updaters``, options); ``None``: ``model.learn``.
    :param recipe: ``"FILE ENV_ID"``, the yml entry the configuration is built from (or changes), or ``ONE_LINER``
        (QTOpt's defaults: ``model_kwargs`` are all the arguments, none by default); ``None``: built
        from the defaults above.
    :param pretrain_steps: Offline pre-training gradient steps after the offline data (QTOpt only; 0: none).
    :param hgg_kwargs: Keyword arguments of :class:`sb3_qtopt.HGGCallback`.
    :param env_wrappers: Dotted import paths of further env wrappers of the recipe (``RECIPE_WRAPPERS``), applied
        in order around the seeded env.
    """

    env_id: str
    budget: int
    algo: str = "qtopt"
    buffer: str = "her"
    hgg: bool = False
    offline_steps: int = 0
    offline_mode: str = "paper"
    eval_freq: int = 5_000
    model_kwargs: dict[str, Any] = field(default_factory=dict)
    buffer_kwargs: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    same_run_as: str | None = None
    distributed: dict[str, Any] | None = None
    recipe: str | None = None
    pretrain_steps: int = 0
    hgg_kwargs: dict[str, Any] = field(default_factory=dict)
    env_wrappers: tuple[str, ...] = ()


BUFFER_NAMES: dict[type, str] = {HerReplayBuffer: "her", HerHggReplayBuffer: "normal", EnergyDynamicBuffer: "dynamic"}
# The callbacks a recipe may list, in the order the runner applies them, with the arguments the benchmark takes over.
RECIPE_CALLBACKS = {
    "sb3_qtopt.PDExpertCallback": {"n_offline_steps", "mode"},
    "sb3_qtopt.HGGCallback": None,  # any argument, given to HGGCallback as is
    "sb3_qtopt.OfflinePretrainCallback": {"gradient_steps"},
}
# Entry keys the runner cannot follow (it makes one env, without normalisation or frame stacking).
UNSUPPORTED_KEYS = ("n_envs", "normalize", "frame_stack", "vec_env_wrapper", "env_kwargs", "monitor_kwargs")
HER_KEYS = ("n_sampled_goal", "goal_selection_strategy")
# Wrappers a recipe may add after SeededResetWrapper (and HGGGoalWrapper): they fix an env, the runner applies them.
RECIPE_WRAPPERS = ("sb3_qtopt.common.panda_flip.FlipRewardWrapper",)


def from_recipe(
    file: str | Path, env_id: str, budget: int, description: str, folder: Path | None = None, **fields: Any
) -> Experiment:
    """
    The configuration that trains one yml entry, for the benchmark's budget.

    The buffer's capacity is the benchmark's (``budget + 1000``, see :func:`build`), the entry's
    ``n_timesteps`` is not used (the budget is), and every env is wrapped in ``SeededResetWrapper`` (the
    protocol: a run's episodes are a function of its seed); everything else comes from the entry.

    :param file: ``"qtopt.yml"`` or ``"qtopt_paper.yml"``.
    :param env_id: The entry (an environment id).
    :param budget: Environment steps in total, offline steps included.
    :param description: What the configuration stands for.
    :param folder: Folder to read ``file`` from (default: the shipped files, ``zoo_plugin.hyperparams_file``).
    :param fields: Other fields of :class:`Experiment`.
    :return: The configuration.
    """
    entry = read_entry(env_id, file if folder is None else Path(folder) / file)
    name = f"{Path(file).name} {env_id}"
    unsupported = [key for key in UNSUPPORTED_KEYS if entry.get(key) not in (None, 1, {})]
    if entry.get("policy") != "MultiInputPolicy" or unsupported:
        raise ValueError(f"{name}: the runner trains MultiInputPolicy on one plain env; the entry sets {unsupported}")
    kwargs = constructor_kwargs(entry)
    kwargs.pop("buffer_size", None)  # the benchmark's: its budget
    buffer_class = kwargs.pop("replay_buffer_class")
    buffer_kwargs = dict(kwargs.pop("replay_buffer_kwargs", None) or {})
    recipe: dict[str, Any] = dict(
        buffer=BUFFER_NAMES[buffer_class], offline_steps=0, pretrain_steps=0, hgg=False, hgg_kwargs={}, offline_mode="paper"
    )
    callbacks = named_specs(entry.get("callback"))
    order = [callback for callback, _ in callbacks]
    if order != [callback for callback in RECIPE_CALLBACKS if callback in order]:
        raise ValueError(f"{name}: the runner takes the callbacks {list(RECIPE_CALLBACKS)} in this order, got {order}")
    for callback, callback_kwargs in callbacks:
        taken = RECIPE_CALLBACKS[callback]
        if taken is not None and not set(callback_kwargs) <= taken:
            raise ValueError(f"{name}: {callback} takes {sorted(taken)} in the runner, got {sorted(callback_kwargs)}")
        if callback == "sb3_qtopt.PDExpertCallback":
            recipe["offline_steps"] = callback_kwargs["n_offline_steps"]
            recipe["offline_mode"] = callback_kwargs.get("mode", "paper")
        elif callback == "sb3_qtopt.HGGCallback":
            recipe.update(hgg=True, hgg_kwargs=callback_kwargs)
        else:
            recipe["pretrain_steps"] = callback_kwargs["gradient_steps"]
    wrappers = [wrapper for wrapper, _ in named_specs(entry.get("env_wrapper"))]
    expected = (
        ["sb3_qtopt.SeededResetWrapper", "sb3_qtopt.HGGGoalWrapper"] if recipe["hgg"] else ["sb3_qtopt.SeededResetWrapper"]
    )
    if any(wrapper not in expected + list(RECIPE_WRAPPERS) for wrapper in wrappers):
        raise ValueError(
            f"{name}: the runner wraps the env in {expected} and {list(RECIPE_WRAPPERS)}, the entry in {wrappers}"
        )
    recipe["env_wrappers"] = tuple(wrapper for wrapper in wrappers if wrapper in RECIPE_WRAPPERS)
    return Experiment(
        env_id,
        budget,
        model_kwargs=kwargs,
        buffer_kwargs=buffer_kwargs,
        description=description,
        recipe=name,
        **{**recipe, **fields},
    )


def with_levers(
    base: Experiment,
    description: str,
    model_kwargs: dict[str, Any] | None = None,
    buffer_kwargs: dict[str, Any] | None = None,
    **fields: Any,
) -> Experiment:
    """
    A configuration that changes another one: its model and buffer arguments updated, ``policy_kwargs`` key by key.

    :param base: The configuration it changes (a recipe, or one built on a recipe).
    :param description: What the configuration stands for.
    :param model_kwargs: Arguments of the algorithm to set (``policy_kwargs``: the keys to set in the base's).
    :param buffer_kwargs: Arguments of the replay buffer to set.
    :param fields: Other fields of :class:`Experiment` to set.
    :return: The new configuration (``base`` is not changed).
    """
    kwargs = dict(base.model_kwargs)
    levers = dict(model_kwargs or {})
    if "policy_kwargs" in levers:
        policy_kwargs = {**kwargs.get("policy_kwargs", {}), **levers.pop("policy_kwargs")}
        # A CEM or ensemble setting given in policy_kwargs replaces the recipe's top-level alias of it.
        for key in POLICY_ALIASES:
            if key in policy_kwargs:
                kwargs.pop(key, None)
        kwargs["policy_kwargs"] = policy_kwargs
    kwargs.update(levers)
    return dataclasses.replace(
        base,
        model_kwargs=kwargs,
        buffer_kwargs={**base.buffer_kwargs, **(buffer_kwargs or {})},
        description=description,
        same_run_as=fields.pop("same_run_as", None),
        **fields,
    )


def normal_buffer(paper: Experiment, description: str, **fields: Any) -> Experiment:
    """
    The paper's recipe with a normal buffer: HerHggReplayBuffer holding offline + online data, sampled uniformly.

    :param paper: The paper's recipe (``qtopt_paper.yml``).
    :param description: What the configuration stands for.
    :param fields: Other fields of :class:`Experiment` to set.
    :return: The configuration (its buffer keeps the recipe's HER settings only).
    """
    her = {key: value for key, value in paper.buffer_kwargs.items() if key in HER_KEYS}
    return dataclasses.replace(
        paper,
        buffer="normal",
        buffer_kwargs=her,
        description=description,
        same_run_as=fields.pop("same_run_as", None),
        **fields,
    )


def _paper_kwargs() -> dict[str, Any]:
    """The QTOpt arguments of the paper's recipe (``qtopt_paper.yml``), without the buffer's."""
    return from_recipe(PAPER_FILE, "PandaPickAndPlace-v3", 1, "").model_kwargs


# The paper recipe's QTOpt settings: the base of the configurations built without a recipe (tests, FetchReach,
# benchmarks/distributed.py).
QTOPT_KWARGS: dict[str, Any] = _paper_kwargs()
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
HER_KWARGS: dict[str, Any] = dict(n_sampled_goal=4, goal_selection_strategy="future")

# Issue 13's v3 (with the buffer's relabel_dones=True): act on the mean of the Q-heads.
V3_LEVERS: dict[str, Any] = dict(policy_kwargs=dict(action_heads="mean"))
# v3 with the critics' inputs (observation and goals) normalised by their running mean/std, clipped at 5.
V5_LEVERS: dict[str, Any] = dict(policy_kwargs=dict(action_heads="mean", normalize_observations=True))
# v3 acting with a wider CEM search.
V8_LEVERS: dict[str, Any] = dict(policy_kwargs=dict(action_heads="mean", cem_samples=256, cem_elites=10, cem_iterations=3))
# v8 with a wider Bellman-target search: 32 samples, 4 elites, 2 iterations instead of 16 / 4 / 1.
V13_LEVERS: dict[str, Any] = dict(
    policy_kwargs={**V8_LEVERS["policy_kwargs"], "target_cem_samples": 32, "target_cem_iterations": 2}
)


def linear_decay(start: float, end: float) -> Callable[[float], float]:
    """
    Learning-rate schedule from ``start`` to ``end`` over the run (SB3 passes the progress remaining, 1 -> 0).

    :param start: Value at the start of learning.
    :param end: Value at the end.
    :return: The schedule.
    """
    return lambda progress_remaining: end + (start - end) * progress_remaining


PICK = "PandaPickAndPlace-v3"
PUSH = "PandaPush-v3"
FETCH_PICK = "FetchPickAndPlace-v4"
FETCH_PUSH = "FetchPush-v4"
BUDGET = 150_000
ABLATION_BUDGET = 60_000


def grid(folder: Path | None = None) -> dict[str, Experiment]:
    """
    The grid, built from the hyperparameter files.

    :param folder: Folder holding ``qtopt.yml`` and ``qtopt_paper.yml`` (default: the shipped files).
    :return: Configuration name -> configuration.
    """

    def recipe(file: str, env_id: str, budget: int, description: str, **fields: Any) -> Experiment:
        return from_recipe(file, env_id, budget, description, folder=folder, **fields)

    paper = {env_id: recipe(PAPER_FILE, env_id, BUDGET, "") for env_id in (PICK, PUSH)}
    pick_ablation = dataclasses.replace(paper[PICK], budget=ABLATION_BUDGET)

    def relabelled(env_id: str, budget: int, levers: dict[str, Any], description: str, **fields: Any) -> Experiment:
        """Issue 13's base: the paper's recipe in a normal buffer, terminal relabelled successes (relabel_dones)."""
        base = normal_buffer(paper[env_id], "", budget=budget)
        return with_levers(base, description, levers, dict(relabel_dones=True), **fields)

    def utd2_distributed(env_id: str, levers: dict[str, Any], description: str) -> Experiment:
        """A relabelled configuration with 2 gradient steps per env step, through distributed.learn (1 + 1)."""
        return relabelled(
            env_id,
            BUDGET,
            {**levers, "gradient_steps": 2},
            description,
            distributed=dict(n_collectors=1, n_bellman_updaters=1),
        )

    experiments: dict[str, Experiment] = {
        "pickplace_full_her": dataclasses.replace(paper[PICK], description="headline: PD 30k + dynamic buffer + HER + EBP"),
        "pickplace_full_hgg": dataclasses.replace(
            paper[PICK], hgg=True, description="headline: PD 30k + dynamic buffer + HGG + EBP"
        ),
        "pickplace_full_her_conservative": with_levers(
            paper[PICK], "headline + conservative penalty 0.1", dict(conservative_weight=0.1, conservative_samples=4)
        ),
        "pickplace_normal_her": normal_buffer(
            paper[PICK], "headline with a normal buffer: offline data kept, sampled uniformly"
        ),
        "pickplace_tqc_her": Experiment(PICK, BUDGET, algo="tqc", buffer="her", offline_steps=0, description="TQC + HER"),
        # Issue 13 candidates (learning quality): each adds levers to the normal-buffer headline.
        "pickplace_v2_relabel": relabelled(PICK, BUDGET, {}, "normal buffer + terminal relabelled successes"),
        "pickplace_v3_relabel_mean_heads": relabelled(
            PICK,
            BUDGET,
            V3_LEVERS,
            "normal buffer + terminal relabelled successes + acting on the mean of the Q-heads",
            same_run_as="pickplace_v3_300k",
        ),
        # The same run continued to 300k env steps; its runs cut at 150k count as runs of the above.
        "pickplace_v3_300k": relabelled(PICK, 2 * BUDGET, V3_LEVERS, "v3 recipe run to 300k env steps"),
        "pickplace_v4_lr_decay": relabelled(
            PICK,
            BUDGET,
            {**V3_LEVERS, "learning_rate": linear_decay(1e-3, 1e-4)},
            "v3 + learning rate decayed linearly from 1e-3 to 1e-4 (against late-run policy churn)",
        ),
        "pickplace_v5_obs_norm": relabelled(
            PICK,
            BUDGET,
            V5_LEVERS,
            "v3 + running mean/std normalisation of observations and goals (clip 5, as the HER reference)",
            same_run_as="pickplace_v5_300k",
        ),
        # The same run continued to 300k env steps; its runs cut at 150k count as runs of the above.
        "pickplace_v5_300k": relabelled(PICK, 2 * BUDGET, V5_LEVERS, "v5 recipe run to 300k env steps"),
        # Twice the gradient steps per env step; through distributed.learn (1 collector + 1 updater) its wall time on
        # 2 cores is about a synchronous v3 run's on one.
        "pickplace_v6_utd2_distributed": utd2_distributed(
            PICK, V3_LEVERS, "v3 with 2 gradient steps per env step, distributed (1 collector + 1 updater)"
        ),
        # RLPD's symmetric sampling (Ball et al., 2023): half of every batch from the offline data, all run long (the
        # normal buffer's share falls from 100% to 20% as online data comes in). No energy prioritisation, no retirement.
        "pickplace_v7_symmetric": with_levers(
            paper[PICK],
            "v3 with half of every batch from the offline data all run (RLPD's symmetric sampling)",
            V3_LEVERS,
            dict(dynamic=False, energy_sampling_prob=0.0, offline_sample_ratio=0.5, relabel_dones=True),
        ),
        # A wider acting search (4x the samples, 3 iterations): re-evaluating trained v3-style models with it raised
        # their success by 0.02-0.09 (benchmarks/diagnostics/acting_cem.py); here it acts so from the first step on.
        "pickplace_v8_acting_cem": relabelled(
            PICK,
            BUDGET,
            V8_LEVERS,
            "v3 acting with a wider CEM search (256 samples, 10 elites, 3 iterations instead of 64 / 6 / 2)",
        ),
        # HER-compatible n-step returns: 3 rewards of the episode under the sample's own goal, cut at the first
        # success; the rest of v8 unchanged.
        "pickplace_v9_n_step3": relabelled(
            PICK, BUDGET, {**V8_LEVERS, "n_steps": 3}, "v8 with 3-step returns (relabelled goals scored at every step)"
        ),
        # The two levers that moved PickAndPlace, together: v8's acting search and v6's 2 gradient steps per env step.
        "pickplace_v10_utd2_acting_cem": utd2_distributed(
            PICK, V8_LEVERS, "v8 with 2 gradient steps per env step, distributed (1 collector + 1 updater)"
        ),
        # A wider target search: on trained critics the 16 x 4 x 1 search falls short of the converged TD target, most
        # with the grip at the object (benchmarks/diagnostics/target_cem.py); 32 x 4 x 2 closes about half of that gap.
        "pickplace_v13_target_cem": relabelled(
            PICK,
            BUDGET,
            V13_LEVERS,
            "v8 with a wider target search (32 samples, 4 elites, 2 iterations instead of 16 / 4 / 1)",
        ),
        # The two levers that moved PickAndPlace, together: v5's normalised critic inputs and v8's acting search.
        "pickplace_v14_obs_norm_acting_cem": relabelled(
            PICK,
            BUDGET,
            {"policy_kwargs": {**V8_LEVERS["policy_kwargs"], "normalize_observations": True}},
            "v5 acting with v8's wider CEM search (256 / 10 / 3): observation/goal normalisation + the wider search",
        ),
        # v5 with 2 gradient steps per env step. Needs both cores of a 2-core machine (collector + updater).
        "pickplace_v15_obs_norm_utd2": utd2_distributed(
            PICK, V5_LEVERS, "v5 with 2 gradient steps per env step, distributed (1 collector + 1 updater)"
        ),
        # The zoo's PandaPickAndPlace-v3 entry (v19: v5 acting on Q(s, a) - 0.2 |a|^2, Push's recipe).
        "pickplace_recipe": recipe(
            ZOO_FILE, PICK, BUDGET, "v5 acting on Q(s, a) - 0.2 |a|^2", same_run_as="pickplace_recipe_300k"
        ),
        # The same run continued to 300k env steps; its runs cut at 150k count as runs of the above.
        "pickplace_recipe_300k": recipe(ZOO_FILE, PICK, 2 * BUDGET, "v19 recipe run to 300k env steps"),
        # Time to solve: the zoo recipe with half the gradient steps (one every second env step), so that the learning
        # side (target CEM + gradient step, ~70% of a run's time) costs half per env step.
        "pickplace_recipe_utd05": with_levers(
            recipe(ZOO_FILE, PICK, BUDGET, ""),
            "the zoo recipe with one gradient step every second env step",
            dict(train_freq=2),
        ),
        # Time to solve: the zoo recipe with the critic loss's products and the targets' final scoring in bfloat16
        # (the target CEM already scores in bfloat16 on a CPU with AVX512-BF16).
        "pickplace_recipe_bf16": with_levers(
            recipe(ZOO_FILE, PICK, BUDGET, ""),
            "the zoo recipe with bfloat16 updates",
            dict(policy_kwargs=dict(update_bfloat16=True)),
        ),
        # Hybrid actions: the object recipe on PickAndPlace with the gripper as an open/close choice
        # (DiscreteGripperWrapper), against pickplace_recipe's continuous gripper.
        "pickplace_hybrid_recipe": recipe(
            ZOO_FILE, "PandaPickAndPlaceHybrid-v3", BUDGET, "the object recipe, continuous arm + discrete gripper"
        ),
        # v13's recipe on Push, against v3's.
        "push_v13_target_cem": relabelled(
            PUSH, BUDGET, V13_LEVERS, "Push, v8 acting search + v13's wider target search (32 x 4 x 2)"
        ),
        # v5's observation/goal normalisation on Push, against v3's.
        "push_v5_obs_norm": relabelled(PUSH, BUDGET, V5_LEVERS, "Push, v3 recipe + observation/goal normalisation"),
        # With gamma 0.95 a step nearer success 26 steps out (the PD expert's mean episode) is worth 0.26, with
        # 0.98 it is worth 0.59, so the argmax has more to go on far from the goal.
        "push_v16_gamma098": relabelled(
            PUSH,
            BUDGET,
            {**V5_LEVERS, "gamma": 0.98, "target_bounds": (-1 / (1 - 0.98), 0.0)},
            "Push, v5 with gamma 0.98 (targets clipped to [-50, 0])",
        ),
        # v5 with the learning rate decayed linearly from 1e-3 to 1e-4, against late-run policy churn (v4 on v3).
        "push_v17_lr_decay": relabelled(
            PUSH,
            BUDGET,
            {**V5_LEVERS, "learning_rate": linear_decay(1e-3, 1e-4)},
            "Push, v5 + learning rate decayed linearly from 1e-3 to 1e-4",
        ),
        # The zoo's PandaPush-v3 entry (v18: v5 acting on Q(s, a) - 0.2 |a|^2, gentler pushes).
        "push_recipe": recipe(
            ZOO_FILE, PUSH, BUDGET, "Push, v5 acting on Q(s, a) - 0.2 |a|^2 (gentler pushes)", same_run_as="push_recipe_300k"
        ),
        # The same run continued to 300k env steps; its runs cut at 150k count as runs of the above.
        "push_recipe_300k": recipe(ZOO_FILE, PUSH, 2 * BUDGET, "Push, v18 recipe run to 300k env steps"),
        # The other panda-gym object tasks on the same recipe (their zoo entries merge Push's): Slide and Stack with
        # their PD experts, Flip without one (all 150k steps online). The _300k runs cut at 150k count as runs of both.
        **{
            f"{name}_recipe{suffix}": recipe(
                ZOO_FILE, env_id, budget, description, **({} if suffix else {"same_run_as": f"{name}_recipe_300k"})
            )
            for name, env_id, description in (
                ("slide", "PandaSlide-v3", "Slide, the object recipe with the striking PD expert"),
                ("stack", "PandaStack-v3", "Stack, the object recipe with the stacking PD expert"),
                ("flip", "PandaFlip-v3", "Flip, the object recipe without expert data (no PD expert)"),
            )
            for suffix, budget in (("", BUDGET), ("_300k", 2 * BUDGET))
        },
        "push_v6_utd2_distributed": utd2_distributed(
            PUSH, V3_LEVERS, "Push, v3 recipe, 2 gradient steps per env step, distributed"
        ),
        "push_v3_relabel_mean_heads": relabelled(PUSH, BUDGET, V3_LEVERS, "Push with the v3 recipe"),
        # The v3 recipe through distributed.learn, against its synchronous runs above.
        "pickplace_distributed": relabelled(
            PICK,
            BUDGET,
            V3_LEVERS,
            "v3 recipe through distributed.learn, 1 collector + 1 Bellman updater",
            distributed=dict(n_collectors=1, n_bellman_updaters=1),
        ),
        "push_full_her": dataclasses.replace(paper[PUSH], description="PD 30k + dynamic buffer + HER + EBP"),
        "push_tqc_her": Experiment(PUSH, BUDGET, algo="tqc", buffer="her", offline_steps=0, description="TQC + HER"),
        # Fig. 5
        "fig5_online": dataclasses.replace(
            normal_buffer(pick_ablation, "online-only QT-Opt"), buffer="her", offline_steps=0, pretrain_steps=0
        ),
        "fig5_normal": normal_buffer(pick_ablation, "normal buffer, offline + online", same_run_as="pickplace_normal_her"),
        # Fig. 6
        "fig6_paper_mix": dataclasses.replace(
            pick_ablation, description="dynamic, paper PD mixture", same_run_as="pickplace_full_her"
        ),
        "fig6_pd_episode": dataclasses.replace(
            pick_ablation, offline_mode="pd_episode", description="dynamic, PD per episode"
        ),
        "fig6_random": dataclasses.replace(pick_ablation, offline_mode="random", description="dynamic, random bootstrap"),
        # Fig. 7
        "fig7_her_dynamic": dataclasses.replace(pick_ablation, description="HER + dynamic", same_run_as="pickplace_full_her"),
        "fig7_hgg_dynamic": dataclasses.replace(pick_ablation, hgg=True, description="HGG + dynamic"),
        "fig7_her_normal": normal_buffer(pick_ablation, "HER + normal", same_run_as="fig5_normal"),
        "fig7_hgg_normal": normal_buffer(pick_ablation, "HGG + normal", hgg=True),
        # Fig. 8
        "fig8_30k": dataclasses.replace(pick_ablation, description="30k offline steps", same_run_as="pickplace_full_her"),
        "fig8_10k": dataclasses.replace(pick_ablation, offline_steps=10_000, description="10k offline steps"),
        # gymnasium-robotics Fetch tasks (MuJoCo): the zoo's Fetch entries (the paper's method) against TQC + HER
        "fetch_pickplace_full_her": recipe(ZOO_FILE, FETCH_PICK, BUDGET, "Fetch: PD 30k + dynamic buffer + HER + EBP"),
        "fetch_pickplace_full_hgg": recipe(
            ZOO_FILE, FETCH_PICK, BUDGET, "Fetch: PD 30k + dynamic buffer + HGG + EBP", hgg=True
        ),
        "fetch_pickplace_tqc_her": Experiment(
            FETCH_PICK, BUDGET, algo="tqc", buffer="her", offline_steps=0, description="Fetch: TQC + HER"
        ),
        "fetch_push_full_her": recipe(ZOO_FILE, FETCH_PUSH, BUDGET, "Fetch: PD 30k + dynamic buffer + HER + EBP"),
        "fetch_push_tqc_her": Experiment(
            FETCH_PUSH, BUDGET, algo="tqc", buffer="her", offline_steps=0, description="Fetch: TQC + HER"
        ),
        "fetch_reach_her": Experiment(
            "FetchReach-v4", 10_000, buffer="her", offline_steps=0, eval_freq=1_000, description="Fetch: online QT-Opt + HER"
        ),
    }
    # TQC + HER given the shipped recipe's PD-expert data (the same episodes for the same seed): the baseline beside
    # the recipe in benchmarks/time_to_solve.py.
    for env_id, shipped, name in (
        (PICK, "pickplace_recipe", "pickplace_tqc_her_pd"),
        (PUSH, "push_recipe", "push_tqc_her_pd"),
    ):
        experiments[name] = Experiment(
            env_id,
            BUDGET,
            algo="tqc",
            buffer="her",
            offline_steps=experiments[shipped].offline_steps,
            offline_mode=experiments[shipped].offline_mode,
            description=f"TQC + HER with {shipped}'s PD-expert data",
        )
    # The one-liner QTOpt("MultiInputPolicy", env): QTOpt's defaults for goal envs and its default buffer, with the
    # shipped recipe's PD-expert data and pre-training, against that recipe (issue 35).
    for env_id, shipped, name in ((PICK, "pickplace_recipe", "pickplace_oneliner"), (PUSH, "push_recipe", "push_oneliner")):
        experiments[name] = Experiment(
            env_id,
            BUDGET,
            buffer="default",
            offline_steps=experiments[shipped].offline_steps,
            offline_mode=experiments[shipped].offline_mode,
            pretrain_steps=experiments[shipped].pretrain_steps,
            recipe=ONE_LINER,
            description=f"the one-liner QTOpt('MultiInputPolicy', env) + {shipped}'s PD-expert data and pre-training",
        )
    _check_shared_runs(experiments)
    return experiments


def _check_shared_runs(experiments: dict[str, Experiment]) -> None:
    """Fail if a ``same_run_as`` pair drifts apart in anything but the budget."""
    for name, experiment in experiments.items():
        if experiment.same_run_as is None:
            continue
        source = experiments[experiment.same_run_as]
        ignored = {"budget", "description", "same_run_as"}
        differing = [key for key in vars(experiment) if key not in ignored and vars(experiment)[key] != vars(source)[key]]
        if differing or source.budget < experiment.budget:
            raise ValueError(f"{name} cannot share the runs of {experiment.same_run_as}: differs in {differing or 'budget'}")


# Configurations that left the grid: pickplace_v1_relabel_ln (LayerNorm critics), pickplace_v11_acting_snapshots and
# pickplace_v12_eval_snapshots (acting on snapshots of the online critic), levers QTOptPolicy dropped, and
# fig7_hgg_normal_callback (fig7_hgg_normal rerun once HGG became a callback). Their runs: benchmarks/results/PRUNED.md.
EXPERIMENTS: dict[str, Experiment] = grid()

# Tiny runs for the runner's crash-safety tests (tests/test_run_crash_safety.py): run.py accepts them, but
# they stay out of the grid, ``--list`` and the report.
_TINY_KWARGS: dict[str, Any] = dict(batch_size=32, learning_starts=100, policy_kwargs=dict(net_arch=[16, 16]))
TEST_EXPERIMENTS: dict[str, Experiment] = {
    "test_tiny_reach": Experiment("PandaReach-v3", 500, eval_freq=100, model_kwargs=_TINY_KWARGS, description="tests"),
    "test_tiny_reach_tqc": Experiment(
        "PandaReach-v3",
        500,
        algo="tqc",
        eval_freq=100,
        model_kwargs={**_TINY_KWARGS, "policy_kwargs": dict(net_arch=[16, 16], n_critics=2)},
        description="tests",
    ),
    "test_tiny_reach_distributed": Experiment(
        "PandaReach-v3",
        500,
        buffer="normal",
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


def _import_name(name: str) -> Any:
    """The object a dotted import path (``package.module.Name``) names."""
    module, _, attribute = name.rpartition(".")
    return getattr(importlib.import_module(module), attribute)


BUFFER_CLASSES: dict[str, type | None] = {name: buffer_class for buffer_class, name in BUFFER_NAMES.items()}
BUFFER_CLASSES["default"] = None  # QTOpt chooses (HerHggReplayBuffer for a goal env, its relabel_dones by task)


def build(experiment: Experiment, seed: int) -> tuple[BaseAlgorithm, list[BaseCallback]]:
    """
    Build the model and its pre-learning callbacks for one run.

    :param experiment: The configuration.
    :param seed: Random seed of the run.
    :return: The model and the callbacks to pass to ``learn()``.
    """
    from sb3_qtopt import OfflinePretrainCallback, PDExpertCallback

    ensure_env_registered(experiment.env_id)  # panda-gym or gymnasium-robotics, imported where needed
    seeded = _seeded_hgg_env if experiment.hgg else SeededResetWrapper
    extra = [_import_name(name) for name in experiment.env_wrappers]

    def wrapper(env: gym.Env) -> gym.Env:
        env = seeded(env)
        for wrapper_class in extra:
            env = wrapper_class(env)
        return env

    env = make_vec_env(experiment.env_id, n_envs=1, seed=seed, wrapper_class=wrapper)
    if experiment.recipe is not None:  # the recipe's arguments, all of them
        model_kwargs, buffer_kwargs = dict(experiment.model_kwargs), dict(experiment.buffer_kwargs)
    else:
        base = QTOPT_KWARGS if experiment.algo == "qtopt" else TQC_KWARGS
        model_kwargs, buffer_kwargs = {**base, **experiment.model_kwargs}, {**HER_KWARGS, **experiment.buffer_kwargs}

    algo_class: Callable[..., BaseAlgorithm] = QTOpt if experiment.algo == "qtopt" else TQC
    model = algo_class(
        "MultiInputPolicy",
        env,
        # Never full within the budget, so that the capacity does not matter.
        buffer_size=experiment.budget + 1_000,
        replay_buffer_class=BUFFER_CLASSES[experiment.buffer],
        replay_buffer_kwargs=buffer_kwargs,
        seed=seed,
        **model_kwargs,
    )
    callbacks: list[BaseCallback] = []
    if experiment.offline_steps > 0:
        callbacks.append(PDExpertCallback(n_offline_steps=experiment.offline_steps, mode=experiment.offline_mode, seed=seed))
    # After the PD data (its episodes join the pool), before pre-training: the first goals are chosen as before.
    if experiment.hgg:
        callbacks.append(HGGCallback(**experiment.hgg_kwargs))
    if experiment.offline_steps > 0 and experiment.pretrain_steps > 0 and experiment.algo == "qtopt":
        callbacks.append(OfflinePretrainCallback(experiment.pretrain_steps))
    return model, callbacks
