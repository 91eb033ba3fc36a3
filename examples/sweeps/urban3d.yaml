# Issue 15: navigation in 3D (`uavflow/UrbanFlow3D-v0`, its `default` preset) through the 3D
# urban flow, whose two buildings have different heights (1 h and 0.5 h): PPO+LSTM and PPO,
# seeds 0-2, trained on the train record, tested on the held-out record, beside the 3D
# straight-line and planner baselines on the same episodes.
#   uavflow flow generate -c urban3d -o flows3d/     # train + held-out records, ~22 min
#   uavflow sweep run examples/sweeps/urban3d.yaml                      # about 35 CPU-min
#   uavflow sweep report urban3d
name: urban3d
algos: [ppo-lstm, ppo]
seeds: [0, 1, 2]
overrides:
  env_kind: urban3d
flows:
  - {name: urban3d, train: flows3d/urban3d_train.nc, eval: flows3d/urban3d_heldout.nc}
steps: 5000000
training:
  eval_every: 5
  eval_episodes: 100
  checkpoint_every: 10
resources:
  cpus: 1
  torch_threads: 1
