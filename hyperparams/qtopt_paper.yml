# The paper's method (qtopt_her_hgg_ebp_paper.md), kept reproducible as it is:
#   python -m rl_zoo3.train --algo qtopt --env PandaPickAndPlace-v3 -conf hyperparams/qtopt_paper.yml
# (after a regular install the file is inside the package: python -c "import zoo_plugin; print(zoo_plugin.hyperparams_file('qtopt_paper.yml'))").
#
# PD-expert offline data (30k steps, the paper's mixture: 56% PD / 20% random / 24% PD with random steps, drops
# and open fingers), the dynamic offline/online buffer with energy-based prioritisation (EBP) and HER, plus two
# additions of ours: offline pre-training (5k gradient steps) and bounded fast targets (tau 0.05, a lagged copy
# every 200 steps, targets clipped to [-1/(1-gamma), 0]). benchmarks/configs.py builds
# "pickplace_full_her" / "push_full_her" (and the Fig. 5-8 ablations) from these entries. n_timesteps counts online
# steps only: 30k offline + 120k online = the 150k env steps of the benchmark.
# hyperparams/qtopt.yml (the default file) holds our best measured recipe instead.

PandaPickAndPlace-v3: &paper
  # success: 0.82 +- 0.15 (mean, 95% CI over seeds 0/1/2: 0.76 / 0.88 / 0.82; 50 test episodes) after 150k
  #   env steps incl. 30k offline, 3390-3956 s per run on one core of a 2-core CPU (2026-12-12):
  #   python benchmarks/run.py --configs pickplace_full_her --seeds 0 1 2 --jobs 2
  n_timesteps: !!float 1.2e5
  policy: 'MultiInputPolicy'
  buffer_size: 151000
  batch_size: 256
  learning_rate: !!float 1e-3
  learning_starts: 1000
  gamma: 0.95
  tau: 0.05
  exploration_epsilon: 0.2
  lagged_target_interval: 200
  target_bounds: [-20.0, 0.0]
  n_critics: 2
  cem_samples: 64
  cem_elites: 6
  cem_iterations: 2
  target_cem_samples: 16
  target_cem_elites: 4
  target_cem_iterations: 1
  env_wrapper: sb3_qtopt.SeededResetWrapper
  replay_buffer_class: EnergyDynamicBuffer
  replay_buffer_kwargs: "dict(
    goal_selection_strategy='future',
    n_sampled_goal=4,
    energy_sampling_prob=0.25,
    clip_energy=0.5,
    offline_sample_ratio=0.2,
  )"
  # the paper acts on head 0 of raw inputs with the plain argmax (not QTOpt's goal-env defaults, which our recipe chose)
  policy_kwargs: "dict(net_arch=[256, 256], action_heads='first', normalize_observations=False, action_penalty=0.0)"
  callback:
    - sb3_qtopt.PDExpertCallback:
        n_offline_steps: 30000
    - sb3_qtopt.OfflinePretrainCallback:
        gradient_steps: 5000

PandaPush-v3:
  <<: *paper
  # success: 0.82 / 0.88 / 0.84 at 150k env steps (seeds 0 / 1 / 2; 50 test episodes; 2026-12-12):
  #   python benchmarks/run.py --configs push_full_her --seeds 0 1 2 --jobs 2
