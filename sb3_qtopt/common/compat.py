"""The private names of SB3 and rl-zoo3 that sb3-qtopt relies on, checked in one place.

setup.cfg pins both libraries below their next major version; these lists say which internals an upgrade
within that range must keep, and for rl-zoo3 (``RL_ZOO3_PATCHES``) why ``zoo_plugin`` patches each name and what
change upstream would make the patch unnecessary. ``tests/test_compat.py`` fails, naming every missing symbol,
when one is gone.
"""

import importlib
from dataclasses import dataclass

# "module:Class.attribute" or "module:attribute".
SB3_PRIVATE_NAMES = (
    "stable_baselines3.her.her_replay_buffer:HerReplayBuffer._get_real_samples",
    "stable_baselines3.her.her_replay_buffer:HerReplayBuffer._get_virtual_samples",
    "stable_baselines3.her.her_replay_buffer:HerReplayBuffer._compute_episode_length",
    "stable_baselines3.her.her_replay_buffer:HerReplayBuffer._normalize_obs",
    "stable_baselines3.common.vec_env.base_vec_env:VecEnv._reset_seeds",
    "stable_baselines3.common.off_policy_algorithm:OffPolicyAlgorithm._store_transition",
    "stable_baselines3.common.off_policy_algorithm:OffPolicyAlgorithm._setup_model",
    "stable_baselines3.common.base_class:BaseAlgorithm._wrap_env",
    "stable_baselines3.common.base_class:BaseAlgorithm._excluded_save_params",
    "stable_baselines3.common.base_class:BaseAlgorithm._update_learning_rate",
    "stable_baselines3.common.base_class:BaseAlgorithm._update_current_progress_remaining",
    "stable_baselines3.common.off_policy_algorithm:OffPolicyAlgorithm._setup_learn",
    # learn(progress_bar=True) adds the progress callback here (lines instead of a bar in log files)
    "stable_baselines3.common.base_class:BaseAlgorithm._init_callback",
    "stable_baselines3.common.policies:BaseModel._get_constructor_parameters",
    "stable_baselines3.common.policies:BasePolicy._dummy_schedule",
    # native_bfloat16: whether the CPU computes bfloat16 natively
    "torch.cpu:_is_avx512_bf16_supported",
    "torch.cpu:_is_amx_tile_supported",
)


@dataclass(frozen=True)
class ZooPatch:
    """
    One name of rl-zoo3 that ``zoo_plugin`` changes or relies on.

    :param name: ``"module:attribute"`` of rl-zoo3.
    :param change: What ``zoo_plugin`` does with it.
    :param why: Why ``--algo qtopt`` needs that.
    :param upstream: The rl-zoo3 change that would make the patch unnecessary.
    """

    name: str
    change: str
    why: str
    upstream: str


# Every rl-zoo3 name that zoo_plugin patches or relies on (tests/test_compat.py checks that each exists and that every
# function zoo_plugin wraps is listed). Instance attributes of ExperimentManager (specified_callbacks, _hyperparams,
# custom_hyperparams, trial_id, ...) cannot be listed here: tests/test_zoo.py checks them.
RL_ZOO3_PATCHES = (
    ZooPatch(
        "rl_zoo3.utils:ALGOS",
        "adds ``qtopt`` (sb3_qtopt.QTOpt) when rl_zoo3.utils is imported (the .pth hook)",
        "train/enjoy build their --algo choices from it before --gym-packages are imported",
        "an entry-point group for algorithms, read when ALGOS is built",
    ),
    ZooPatch(
        "rl_zoo3.utils:get_saved_hyperparams",
        "wrapped: a HER subclass (or any QT-Opt run) passes enjoy's ``'HerReplayBuffer' in replay_buffer_class`` test",
        "enjoy passes env= to load() only then, and SB3 cannot rebuild a HER buffer without it",
        "issubclass(cls, HerReplayBuffer), or always passing env= to load()",
    ),
    ZooPatch(
        "rl_zoo3.utils:StoreDict",
        "relied on: -params values are evaluated in rl_zoo3.utils' namespace, where our class names are injected",
        "-params values may name HerHggReplayBuffer, HGGCallback, ... as they name HerReplayBuffer",
        "a registry of names that plugins extend",
    ),
    ZooPatch(
        "rl_zoo3.utils:get_callback_list",
        "relied on: builds the yml's callback list (PDExpertCallback, HGGCallback, OfflinePretrainCallback)",
        "the recipes' callbacks are dotted names with keyword arguments",
        "none (public behaviour; listed because the objective's copy is wrapped)",
    ),
    ZooPatch(
        "rl_zoo3.hyperparams_opt:HYPERPARAMS_SAMPLER",
        "adds the qtopt sampler; every sampler is wrapped to test HER by issubclass and to see the buffer class "
        "and callback list",
        "-optimize and --trial-id need a QT-Opt search space; rl-zoo3 tests ``== HerReplayBuffer``",
        "an entry-point group for samplers, and issubclass in the HER test",
    ),
    ZooPatch(
        "rl_zoo3.hyperparams_opt:HYPERPARAMS_CONVERTER",
        "adds the qtopt converter (raw trial parameters to hyperparameters)",
        "--trial-id reproduces a trial exactly",
        "an entry-point group for samplers and converters",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:get_callback_list",
        "wrapped: inside the objective, the manager's callback list is replaced with the trial's",
        "HGG's sampled c / lipschitz are callback arguments, which rl-zoo3 builds from the yml list",
        "samplers that may return callback arguments, applied by the objective",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:ExperimentManager.__init__",
        "wrapped: ``--algo qtopt`` without -conf reads our qtopt.yml; -i of a checkpoint continues in its run folder",
        "rl-zoo3 looks for hyperparams/<algo>.yml inside its own package only",
        "a lookup of <algo>.yml in the package that provides the algorithm",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:ExperimentManager.objective",
        "wrapped: the trial's configuration is held in a context variable for the samplers and get_callback_list",
        "samplers get only using_her_replay_buffer and the buffer kwargs; --n-jobs threads share the manager",
        "samplers given the whole configuration (buffer class, callbacks)",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:ExperimentManager.read_hyperparameters",
        "wrapped: with --trial-id, the trial's kwargs and HGG values are merged key by key; --trial-id 0 works",
        "rl-zoo3's dict.update drops the configured buffer / policy kwargs and callbacks; ``if self.trial_id`` "
        "ignores trial 0",
        "a key-by-key merge of *_kwargs, and ``trial_id is not None``",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:ExperimentManager.hyperparameters_optimization",
        "wrapped: with an RDB URL, schema and study are created with retries and the study runs with a heartbeat",
        "concurrent workers race on a fresh SQLite file; a killed worker's trial stays RUNNING forever",
        "load_if_exists with retries, and a heartbeat option for --storage",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:ExperimentManager._preprocess_hyperparams",
        "relied on: evaluates the yml strings in rl_zoo3.exp_manager's namespace (our names injected) and sets "
        "specified_callbacks",
        "the recipes name our classes without an import",
        "a registry of names that plugins extend",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:ExperimentManager._preprocess_action_noise",
        "wrapped: for an env without a yml entry, says that the default entry is used (and its steps) and gives "
        "Dict-observation envs MultiInputPolicy",
        "the default entry's MlpPolicy fails on goal envs after the run folder is made, and its 1e5 steps are silent",
        "a per-algorithm default for Dict observations, and a line naming the default entry",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:ExperimentManager.create_callbacks",
        "wrapped: the --save-freq CheckpointCallback keeps the replay buffer; --progress's bar writes lines in logs",
        "rl-zoo3's checkpoints cannot resume QT-Opt (no buffer); rich's bar shows nothing in a log file until the end",
        "a save_replay_buffer option for the checkpoints, and a progress bar that writes to non-terminals",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:ExperimentManager._load_pretrained_agent",
        "wrapped: -i loads the buffer of the checkpoint it names; damaged files raise CorruptFileError",
        "rl-zoo3 loads replay_buffer.pkl for every -i, and a truncated file ends in a bare unpickling error",
        "checkpoint-aware buffer names, and a clear error for damaged files",
    ),
    ZooPatch(
        "rl_zoo3.exp_manager:ExperimentManager.learn",
        "wrapped: with -i, learn(reset_num_timesteps=False)",
        "rl-zoo3 restarts num_timesteps at 0, so logs, checkpoint names and schedules restart",
        "reset_num_timesteps=False when continuing training",
    ),
)
RL_ZOO3_PRIVATE_NAMES = tuple(patch.name for patch in RL_ZOO3_PATCHES)


def missing_names(names: tuple[str, ...]) -> list[str]:
    """
    :param names: ``"module:dotted.attribute"`` entries.
    :return: The entries that cannot be imported or resolved.
    """
    missing = []
    for entry in names:
        module_name, _, attribute_path = entry.partition(":")
        try:
            obj = importlib.import_module(module_name)
            for attribute in attribute_path.split("."):
                obj = getattr(obj, attribute)
        except (ImportError, AttributeError):
            missing.append(entry)
    return missing
