# Independent PPO: a shared actor and a shared critic, both of the AGV's own observation;
# each AGV's advantage comes from its own reward (docs/learners.md, "PPO learners").
family: ppo
mixer: none
central_critic: false
w_global: 0.0
w_local: 1.0
rnn: false
# MLP encoders (no convolutions): on a 2x9x9 observation ~2.5x cheaper per update.
obs_channels: []
state_channels: []
num_envs: 64
rollout_steps: 64
lr: 0.0005
grad_clip: 0.5
log_every: 1
# Evaluations are rare (every eval_every_env_steps): write each at once.
eval_batch: 1
