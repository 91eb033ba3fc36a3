# The authors' optimisation (the `authors` agent preset: 240 gradient steps per batch of 256
# complete episodes, actor 1e-4 / critic 1e-3, entropy 0.01, clip 1.0, no advantage
# normalisation) on the paper's task (`paper` env preset), 3 agents x 3 seeds: issue 13
# experiment A (benchmarks/results/paper_claim_plan.md). The first stage toward the authors'
# 3000 iterations (61.4M env steps): 10M for the PPO agents, 2M for TD3.
#   uavflow sweep run examples/sweeps/paper_task_authors.yaml
#   uavflow sweep report paper_task_authors
name: paper_task_authors
algos: [ppo-lstm, ppo, td3]
seeds: [0, 1, 2]
overrides:
  preset: authors
  env.preset: paper
flows: [builtin]
steps:
  ppo-lstm: 10000000
  ppo: 10000000
  td3: 2000000
training:
  eval_every: 5
  eval_episodes: 100
  checkpoint_every: 10
resources:
  cpus: 1
  torch_threads: 1
