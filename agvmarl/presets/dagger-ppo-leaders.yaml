# dagger-ppo whose warehouse commits leaders first, ties to the older leg
# (env.agent_order=leaders-oldest, docs/simulator.md "Commit orders"): an AGV that means to
# enter another AGV's cell commits after it, as the planners order their own moves. Record
# the demos with the same warehouse: agvmarl dagger --algo dagger-ppo-leaders ...
# At test time an AGV that has come no closer to its target for 2 steps samples from its
# policy (eval_unstick_after: a greedy policy can otherwise stay locked up, as the planners
# would without their rescue).
eval_unstick_after: 2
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
  agent_order: leaders-oldest
