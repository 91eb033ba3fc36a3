# Issue 28's screen (benchmarks/results/paper_best_plan.md, stage 2): candidate ppo-lstm-t64bb59a4 of tune_paper_ppo_lstm_a, validation SR 0.996 at 4,003,840 env steps
# Written by benchmarks/paper_best_screen.py specs; not edited by hand.
#   uavflow sweep run examples/sweeps/paper_best_screen_a_t64bb59a4.yaml
name: paper_best_screen_a_t64bb59a4
algos: [ppo-lstm]
seeds: [0, 1, 2]
overrides: {env.preset: paper, agent.lr: 0.0015279576413731583, agent.lr_schedule: constant, agent.lr_final: 0.2721414460905662,
  agent.entropy_coef: 0.0021151454629898037, agent.entropy_schedule: cosine, agent.lstm_hidden: 64, agent.lstm_layers: 2,
  agent.privileged_critic: false, agent.separate_value: true, agent.aux_motion_coef: 0.1, agent.gamma: 0.99,
  agent.gae_lambda: 0.98, agent.clip: 0.2, agent.epochs: 4, agent.num_envs: 64, agent.rollout_steps: 160,
  agent.minibatch_size: 1280, agent.chunk_len: 40}
flows: [builtin]
steps: 8000000
training: {eval_every: 5, eval_episodes: 100, checkpoint_every: 10}
resources: {cpus: 1, torch_threads: 1}
paper:
  ppo-lstm: [98.7, 0.1]
