# MAPPO started by behaviour cloning of a planner's demonstrations (docs/learners.md,
# "Behaviour cloning start"): --set bc_demos=FILE.npz (agvmarl baseline --demos FILE.npz,
# recorded with the run's env options). The actor acts alone at test time.
family: bc-ppo
mixer: none
central_critic: true
w_global: 1.0
w_local: 0.0
rnn: false
obs_channels: []
state_channels: []
num_envs: 64
rollout_steps: 64
lr: 0.0003
grad_clip: 0.5
log_every: 1
eval_batch: 1
bc_steps: 3000
bc_batch: 256
bc_lr: 0.001
bc_coef: 0.5
bc_anneal_env_steps: 300000
