# A hyperparameter search for PPO on the built-in flow (uavflow tune):
#   uavflow tune examples/sweeps/tune_ppo.yaml       # -> tunes/tune_ppo/best_config.json
#   uavflow train --config tunes/tune_ppo/best_config.json --steps 2000000
# 16 trials of up to 1M env steps; ASHA stops the weak ones after 200k, 400k, ...
name: tune_ppo
algo: ppo
seed: 0
flow: builtin
steps: 1000000
trials: 16
space:
  agent.lr: {loguniform: [1.0e-4, 3.0e-3]}
  agent.epochs: {int: [4, 12]}
  agent.entropy_coef: {loguniform: [1.0e-4, 1.0e-2]}
metric: success_rate
asha: {grace_steps: 200000, reduction_factor: 2}
validation_episodes: 500
resources: {cpus: 1, torch_threads: 1}
