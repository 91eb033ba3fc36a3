# Issue 28's screen (benchmarks/results/paper_best_plan.md, stage 2): today's PPO+LSTM (the `default` agent preset, lstm_decline's cell D) on flow v2, the yardstick of rule R2
# Written by benchmarks/paper_best_screen.py specs; not edited by hand.
#   uavflow sweep run examples/sweeps/paper_best_screen_today.yaml
name: paper_best_screen_today
algos: [ppo-lstm]
seeds: [0, 1, 2]
overrides: {env.preset: paper, agent.target_kl: null, agent.chunk_len: 80}
flows: [builtin]
steps: 8000000
training: {eval_every: 5, eval_episodes: 100, checkpoint_every: 10}
resources: {cpus: 1, torch_threads: 1}
paper:
  ppo-lstm: [98.7, 0.1]
