# Issue 31's experiment (benchmarks/results/unseen_cities_plan.md): PPO+LSTM and PPO with their
# `default` presets trained on a family of 24 cities, checkpoints selected on 4 more, tested on
# 8 cities and the paper's layout that neither training nor selection saw. Budgets, cadence
# and seeds as paper_table.yaml (the same agents on the paper's layout alone), so the two
# differ only in the flow.
#   uavflow flow generate -c urban-family --spec examples/urban_family_unseen.yaml --out families/unseen
#   uavflow sweep run examples/sweeps/unseen_cities.yaml       # 6 trials
#   uavflow sweep report unseen_cities --out report_unseen_cities
name: unseen_cities
algos: [ppo-lstm, ppo]
seeds: [0, 1, 2]
flows:
  - name: cities
    train: families/unseen/family.json
steps:
  ppo-lstm: 8000000
  ppo: 8000000
training:
  eval_every: 5
  eval_episodes: 100
  checkpoint_every: 10
resources:
  cpus: 1
  torch_threads: 1
