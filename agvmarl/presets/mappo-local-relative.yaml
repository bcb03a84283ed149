# mappo-local with the scale-free `relative` observation (docs/simulator.md): each cell's
# shortest-path distance to the target minus the AGV's own, in steps. The same learner;
# a separate name so that its runs and the default observation's stay apart in the grid.
family: ppo
mixer: none
central_critic: true
w_global: 1.0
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
env:
  observation: relative
