# A two-trial sweep that finishes in about a minute on 2 cores (Ray start-up included):
#   uavflow sweep run examples/sweeps/smoke.yaml && uavflow sweep report smoke
# PPO on the built-in flow, seeds 0 and 1, 8 sub-envs x 80 steps = 640 env steps per
# iteration, 10 iterations; an evaluation (on 50 held-out episodes) and a step checkpoint
# every 2 iterations.
name: smoke
algos: [ppo]
seeds: [0, 1]
flows: [builtin]
steps: 6400
overrides:
  agent.num_envs: 8
  agent.minibatch_size: 160
training:
  eval_every: 2
  eval_episodes: 50
  eval_envs: 50
  checkpoint_every: 2
resources:
  cpus: 1
  torch_threads: 1
