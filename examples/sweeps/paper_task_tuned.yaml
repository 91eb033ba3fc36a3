# Our tuned (`default`) agents on the paper's task (the `paper` env preset: 12 observations,
# no velocity, no flow), issue 13 experiment B (benchmarks/results/paper_claim_plan.md):
# 3 agents x 5 seeds; PPO+LSTM and PPO to 30M env steps, TD3 to 2M. Larger than one
# session on 2 cores: run it again to resume every unfinished trial from its last.pt.
#   uavflow sweep run examples/sweeps/paper_task_tuned.yaml
#   uavflow sweep report paper_task_tuned
name: paper_task_tuned
algos: [ppo-lstm, ppo, td3]
seeds: [0, 1, 2, 3, 4]
overrides:
  env.preset: paper
flows: [builtin]
steps:
  ppo-lstm: 30000000
  ppo: 30000000
  td3: 2000000
training:
  eval_every: 5
  eval_episodes: 100
  checkpoint_every: 10
resources:
  cpus: 1
  torch_threads: 1
