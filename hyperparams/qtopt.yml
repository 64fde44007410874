# QT-Opt hyperparameters for rl-zoo3: python -m rl_zoo3.train --algo qtopt --env PandaReach-v3
#
# Installed with sb3-qtopt and read by default for `--algo qtopt` (`-conf FILE` replaces it,
# `-params key:value` overrides single entries). This file is the canonical copy: regular installs
# ship a copy inside zoo_plugin/, editable installs read this one.
#
# As in rl-zoo3's own files, the replay_buffer_class / replay_buffer_kwargs / policy_kwargs strings
# are evaluated by the zoo; QTOpt, HerHggReplayBuffer, EnergyDynamicBuffer, HGGGoalWrapper,
# HGGCallback, PDExpertCallback and the sb3_qtopt package can be named there without an import.
# env_wrapper and callback take dotted import paths. A `<<: *anchor` merge copies `callback` too: an
# entry that inherits the expert callbacks without wanting them sets its own (PandaFlip-v3: `[]`). Every Panda entry wraps its env in
# sb3_qtopt.SeededResetWrapper: panda-gym v3 reseeds its tasks (Reach included) from OS entropy at every
# unseeded reset, so without it two runs with the same --seed differ from their second episode on.

# The paper's exact method (dynamic buffer + EBP) for PickAndPlace and Push: hyperparams/qtopt_paper.yml, used
# with -conf (the PickAndPlace and Push entries here are our best measured recipe instead).

# Any other environment: generic and untuned (a line at start says so). Dict observations (goal envs) get
# MultiInputPolicy instead, and QTOpt stores goal envs in a HerHggReplayBuffer (zoo_plugin/registration.py) and
# gives them its goal-env defaults, the object recipe's settings (docs/guide/qtopt.md, "Defaults").
default:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'

# Solves in a few thousand steps on a CPU (README quick start). HER only: no HGG (the goals are
# already easy to reach) and no expert data.
PandaReach-v3:
  # success: 1.00 (20 eval episodes) at 2000 and 3000 steps, seed 0, 47 s on 2 CPU cores (2026-12-12):
  #   OMP_NUM_THREADS=1 python -m rl_zoo3.train --algo qtopt --env PandaReach-v3 -n 3000 --eval-freq 1000 --eval-episodes 20 --seed 0
  # the same (1.00 at 2000 and 3000) with SeededResetWrapper added, 26 s on one core (2026-12-14)
  n_timesteps: 5000
  policy: 'MultiInputPolicy'
  buffer_size: 100000
  batch_size: 256
  learning_rate: !!float 1e-3
  learning_starts: 200
  gamma: 0.95
  tau: 0.05
  exploration_epsilon: 0.1
  lagged_target_interval: 500
  n_critics: 2
  cem_samples: 64
  cem_elites: 6
  cem_iterations: 2
  target_cem_samples: 16
  target_cem_elites: 4
  target_cem_iterations: 1
  target_bounds: null  # measured without the goal-env defaults (docs/guide/qtopt.md, Defaults): no clip, head 0
  # Seeded runs repeat exactly (see the top of this file).
  env_wrapper: sb3_qtopt.SeededResetWrapper
  replay_buffer_class: HerHggReplayBuffer
  replay_buffer_kwargs: "dict(
    goal_selection_strategy='future',
    n_sampled_goal=4,
  )"
  policy_kwargs: "dict(net_arch=[64, 64], action_heads='first', normalize_observations=False, action_penalty=0.0)"

# Object tasks (Push, PickAndPlace, Slide, Stack, Flip): one recipe. PD-expert data in a normal HER buffer with
# relabelled terminal successes (relabel_dones: every panda-gym task ends its episode on success), the critics'
# inputs normalised by their running mean/std, acting on the mean of the Q-heads, offline pre-training, bounded fast
# targets, and an acting CEM that maximises Q(s, a) - 0.2 |a|^2 (action_penalty=0.2: of near-equal actions the gentler
# one, against shoves that send the cube off the table). A task without a PD expert (Flip) keeps everything but the
# two expert callbacks. n_timesteps counts online steps only (30k offline + 120k online: the benchmark's 150k).
# benchmarks/configs.py builds "push_recipe", "pickplace_recipe", "slide_recipe", "stack_recipe" and "flip_recipe"
# from these entries (150k env steps). HGG (Ren et al., 2019) is not part of the recipe; to add it, wrap the env in
# sb3_qtopt.HGGGoalWrapper (after SeededResetWrapper) and list an sb3_qtopt.HGGCallback (e.g. c: 3.0, lipschitz: 5.0)
# between PDExpertCallback and OfflinePretrainCallback.
#
# PandaPush-v3, success at 150k env steps, 50 test episodes: 0.96 / 0.96 / 0.98 / 0.96 (seeds 0-3), mean of the last
#   three evaluations 0.958; first evaluation >= 0.8 at 40k-55k env steps; 2276-2949 s per run
#   on one CPU core beside another run. Without the action penalty 0.88 / 0.86 / 0.90; the paper's method
#   (hyperparams/qtopt_paper.yml) 0.82 / 0.88 / 0.84.
#   Reproduce: python benchmarks/run.py --configs push_recipe --seeds 0 1 2 --jobs 2 (docs/results.md)
# The rest of the recipe is QTOpt's defaults for goal envs, their one home (sb3_qtopt/qtopt/settings.py; the list:
# docs/guide/qtopt.md, "Defaults"): tau 0.05, lagged_target_interval 200, exploration_epsilon 0.2, targets clipped
# to [-1 / (1 - gamma), 0] = [-20, 0] (a -1/0 reward), acting on the mean of the Q-heads with Q(s, a) - 0.2 |a|^2,
# normalised critic inputs; batch 256, learning rate 1e-3, gamma 0.95, 2 critics of 256 x 256, CEM 64 / 6 / 2 to
# act and 16 / 4 / 1 for the targets.
PandaPush-v3: &panda-object-recipe
  n_timesteps: !!float 1.2e5
  policy: 'MultiInputPolicy'
  buffer_size: 200000
  learning_starts: 1000
  env_wrapper: sb3_qtopt.SeededResetWrapper
  replay_buffer_class: HerHggReplayBuffer
  replay_buffer_kwargs: "dict(
    goal_selection_strategy='future',
    n_sampled_goal=4,
    relabel_dones=True,
  )"
  callback:
    - sb3_qtopt.PDExpertCallback:
        n_offline_steps: 30000
    - sb3_qtopt.OfflinePretrainCallback:
        gradient_steps: 5000

# The object recipe above. Success at 150k env steps, 50 test episodes: 1.00 / 0.96 / 0.98 / 1.00 (seeds 0-3), mean
#   of the last three evaluations 0.965; first evaluation >= 0.8 at 45k-60k env steps; 2672-3203 s per run
#   on one CPU core beside another run. Without the action penalty 0.94 / 0.96 / 0.94 / 0.88; the paper's method
#   (hyperparams/qtopt_paper.yml) 0.76 / 0.88 / 0.82.
#   Reproduce: python benchmarks/run.py --configs pickplace_recipe --seeds 0 1 2 --jobs 2 (docs/results.md)
PandaPickAndPlace-v3:
  <<: *panda-object-recipe

# The object recipe above; the PD expert launches the puck towards its goal (out of the arm's reach), 0.98 alone.
# Success at 150k env steps, 50 test episodes, seed 0: 0.38 (0.22-0.52 from 35k on, no trend); 3734 s on one CPU core
#   beside other jobs. Reproduce: python benchmarks/run.py --configs slide_recipe --seeds 0 (docs/results.md)
PandaSlide-v3:
  <<: *panda-object-recipe

# The object recipe above; the PD expert stacks the two cubes (0.95 pure-expert success). HGG is not used here
# anyway: HGGGoalWrapper only moves panda-gym's single "target" marker, Stack has two.
# Success at 150k env steps, 50 test episodes, seed 0: 0.18 (0.16-0.24 from 120k on); 3902 s on one CPU core beside
#   other jobs. Reproduce: python benchmarks/run.py --configs stack_recipe --seeds 0 (docs/results.md)
PandaStack-v3:
  <<: *panda-object-recipe

# The object recipe without its expert callbacks (no PD expert for Flip): 150k online steps. FlipRewardWrapper
# scores relabelled goals one by one: panda-gym 3.0.x's compute_reward returns an n x n matrix for n goals.
# success: not measured yet (benchmarks/run.py --configs flip_recipe --seeds 0, docs/results.md)
PandaFlip-v3:
  <<: *panda-object-recipe
  n_timesteps: !!float 1.5e5
  env_wrapper:
    - sb3_qtopt.SeededResetWrapper
    - sb3_qtopt.common.panda_flip.FlipRewardWrapper
  callback: []

# gymnasium-robotics Fetch tasks (MuJoCo; pip install 'sb3-qtopt[fetch]', docs/guide/fetch.md). rl-zoo3 does not
# import gymnasium_robotics itself: add `--gym-packages gymnasium_robotics`, e.g.
#   python -m rl_zoo3.train --algo qtopt --env FetchReach-v4 --gym-packages gymnasium_robotics
# No SeededResetWrapper: the Fetch envs keep their seeded generator across resets (gymnasium's np_random), so
# seeded runs repeat without it. Fetch episodes never terminate (50 steps, success read at the last one).
FetchReach-v4:
  # Like PandaReach-v3: HER only, no HGG, no expert data.
  # success: 1.00 (20 eval episodes) at 4000 and 5000 steps (0.80 at 3000), seed 0, 73 s on one core (2026-12-14):
  #   OMP_NUM_THREADS=1 python -m rl_zoo3.train --algo qtopt --env FetchReach-v4 --gym-packages gymnasium_robotics -n 5000 --eval-freq 1000 --eval-episodes 20 --seed 0
  n_timesteps: 5000
  policy: 'MultiInputPolicy'
  buffer_size: 100000
  batch_size: 256
  learning_rate: !!float 1e-3
  learning_starts: 200
  gamma: 0.95
  tau: 0.05
  exploration_epsilon: 0.1
  lagged_target_interval: 500
  n_critics: 2
  cem_samples: 64
  cem_elites: 6
  cem_iterations: 2
  target_cem_samples: 16
  target_cem_elites: 4
  target_cem_iterations: 1
  target_bounds: null  # measured without the goal-env defaults (docs/guide/qtopt.md, Defaults): no clip, head 0
  replay_buffer_class: HerHggReplayBuffer
  replay_buffer_kwargs: "dict(
    goal_selection_strategy='future',
    n_sampled_goal=4,
  )"
  policy_kwargs: "dict(net_arch=[64, 64], action_heads='first', normalize_observations=False, action_penalty=0.0)"

# Object tasks: the paper's full method as in hyperparams/qtopt_paper.yml (PD-expert data, 30k steps of the paper's
# mixture, the dynamic buffer with EBP and HER, offline pre-training, bounded fast targets); the Fetch PD experts
# (sb3_qtopt.experts.controllers.fetch_*) succeed in 100% of pure-expert episodes. Same settings as
# benchmarks/configs.py "fetch_push_full_her" / "fetch_pickplace_full_her".
# success: not measured at full length (headline runs: docs/results.md).
# HGG instead of pure HER: env_wrapper sb3_qtopt.HGGGoalWrapper plus an sb3_qtopt.HGGCallback after the
# PDExpertCallback (benchmarks/configs.py "fetch_pickplace_full_hgg").
FetchPush-v4: &fetch-object-defaults
  <<: *panda-object-recipe
  n_timesteps: !!float 1.2e5
  buffer_size: 200000
  batch_size: 256
  tau: 0.05
  lagged_target_interval: 200
  target_bounds: [-20.0, 0.0]
  target_cem_samples: 16
  target_cem_iterations: 1
  env_wrapper: null  # the HGGGoalWrapper of the merged defaults is not wanted (no HGG here)
  replay_buffer_class: EnergyDynamicBuffer
  replay_buffer_kwargs: "dict(
    goal_selection_strategy='future',
    n_sampled_goal=4,
    energy_sampling_prob=0.25,
    clip_energy=0.5,
    energy_temperature=1.0,
    dynamic=True,
    offline_sample_ratio=0.2,
  )"
  # the paper's acting: head 0, raw inputs, no action penalty (not QTOpt's goal-env defaults)
  policy_kwargs: "dict(net_arch=[256, 256], action_heads='first', normalize_observations=False, action_penalty=0.0)"
  callback:
    - sb3_qtopt.PDExpertCallback:
        n_offline_steps: 30000
    - sb3_qtopt.OfflinePretrainCallback:
        gradient_steps: 5000

FetchPickAndPlace-v4:
  <<: *fetch-object-defaults

# Hybrid actions (docs/guide/hybrid.md): PandaPickAndPlace-v3 with a continuous arm and an open/close gripper,
# sb3_qtopt.hybrid.DiscreteGripperWrapper; the plugin registers the id. The object recipe as it is; the PD expert
# drives the wrapped env through sb3_qtopt.hybrid.to_hybrid. success: not measured yet (hybrid vs continuous gripper).
PandaPickAndPlaceHybrid-v3:
  <<: *panda-object-recipe
