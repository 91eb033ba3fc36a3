# Issue 15: PPO+LSTM and PPO on the z = 0 slice of the 3D urban flow (the paper's kind of
# data: a 2D slice of a 3D simulation), with the settings of the committed 2D table
# (examples/sweeps/paper_table.yaml: `default` presets, 8M env steps, seeds 0-2), so the two
# tables stand side by side. Trained on the train record's slice, tested on the held-out one's.
#   uavflow flow generate -c urban3d -o flows3d/     # train + held-out records, ~22 min
#   uavflow sweep run examples/sweeps/slice3d.yaml                      # about 40 CPU-min
#   uavflow sweep report slice3d
name: slice3d
algos: [ppo-lstm, ppo]
seeds: [0, 1, 2]
flows:
  - {name: slice3d, train: flows3d/urban3d_train_slice.nc, eval: flows3d/urban3d_heldout_slice.nc}
steps: 8000000
training:
  eval_every: 5
  eval_episodes: 100
  checkpoint_every: 10
resources:
  cpus: 1
  torch_threads: 1
