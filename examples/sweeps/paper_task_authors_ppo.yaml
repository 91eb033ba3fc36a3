# The authors' optimisation (the `authors` agent preset: 240 gradient steps per batch of 256
# complete episodes, actor 1e-4 / critic 1e-3, entropy 0.01, clip 1.0, no advantage
# normalisation) on the paper's task (`paper` env preset), 3 seeds: issue 13 experiment A
# (benchmarks/results/paper_claim_plan.md), the PPO agents' part (TD3's is
# paper_task_authors_td3.yaml). The first stage toward the authors' 3000 iterations (61.4M env
# steps): 10M steps, about 30 min per PPO+LSTM trial on one quiet core (train.md: 5.5k steps/s).
#   uavflow sweep run examples/sweeps/paper_task_authors_ppo.yaml
#   uavflow sweep report paper_task_authors_ppo paper_task_authors_td3 --out report_authors
name: paper_task_authors_ppo
algos: [ppo-lstm, ppo]
seeds: [0, 1, 2]
overrides:
  preset: authors
  env.preset: paper
flows: [builtin]
steps: 10000000
training:
  eval_every: 5
  eval_episodes: 100
  checkpoint_every: 10
resources:
  cpus: 1
  torch_threads: 1
