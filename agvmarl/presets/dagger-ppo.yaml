# DAgger (dataset aggregation) then PPO (docs/learners.md, "DAgger"): `agvmarl dagger`
# records a planner's demos, then rounds of cloning them, letting the clone act and the
# planner label its states, aggregating; this preset then clones every round's demos
# (--set bc_demos=A.npz,B.npz,...) and fine-tunes with PPO as mappo-local-relative (record
# the demos with --set observation=relative: a file's warehouse must be the run's).
family: bc-ppo
mixer: none
central_critic: true
w_global: 1.0
w_local: 1.0
rnn: false
obs_channels: []
state_channels: []
num_envs: 64
rollout_steps: 64
lr: 0.0005
grad_clip: 0.5
log_every: 1
eval_batch: 1
bc_steps: 3000
bc_batch: 256
bc_lr: 0.001
bc_coef: 0.5
bc_anneal_env_steps: 300000
env:
  observation: relative
