# Issue 28's confirmation (benchmarks/results/paper_best_plan.md, stage 3): the `paper-best` agent preset,
# seeds [2, 3] of 5 x 30M env steps; split [[0, 1], [2, 3], [4]] from the screen's 5,109 env steps/s per trial.
# Written by benchmarks/paper_best_screen.py confirm; not edited by hand.
#   uavflow sweep run examples/sweeps/paper_best_confirm_b.yaml --num-cpus 2
#   uavflow sweep report paper_best_confirm_a paper_best_confirm_b paper_best_confirm_c \
#       paper_task_tuned_ppo_lstm_a paper_task_tuned_ppo_lstm_b paper_task_tuned_ppo --reference --out <dir>
name: paper_best_confirm_b
algos: [ppo-lstm]
seeds: [2, 3]
overrides: {preset: paper-best, env.preset: paper}
flows: [builtin]
steps: 30000000
training: {eval_every: 5, eval_episodes: 100, checkpoint_every: 10}
resources: {cpus: 1, torch_threads: 1}
paper:
  ppo-lstm: [98.7, 0.1]
