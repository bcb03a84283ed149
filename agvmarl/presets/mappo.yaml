# MAPPO: the same actor; a centralised critic of the AGV's observation and the global
# state, trained on the team reward (docs/learners.md, "PPO learners").
family: ppo
mixer: none
central_critic: true
w_global: 1.0
w_local: 0.0
rnn: false
num_envs: 64
rollout_steps: 64
lr: 0.0005
grad_clip: 0.5
log_every: 1
