"""rl-zoo3 ``-params`` shared by the tests that train through the zoo (values are evaluated by rl-zoo3's StoreDict)."""

# Tiny settings: a few hundred CPU steps take seconds.
TINY_PARAMS = [
    "learning_starts:50",
    "buffer_size:2000",
    "batch_size:16",
    "policy_kwargs:dict(net_arch=[16,16])",
    "cem_samples:8",
    "cem_elites:2",
    "target_cem_samples:8",
    "target_cem_elites:2",
]
# PickAndPlace's callbacks of qtopt.yml, shortened: 100 PD-expert transitions, 20 pre-training steps.
PD_CALLBACKS = (
    "callback:["
    "{'sb3_qtopt.PDExpertCallback': dict(n_offline_steps=100, verbose=1)},"
    "{'sb3_qtopt.OfflinePretrainCallback': dict(gradient_steps=20, verbose=1)}]"
)
