# dagger-ppo-leaders whose AGVs also see what the other AGVs in view carry and whether they
# pick (env.observation=loads, docs/simulator.md): the AGV that stands in the way of an
# entrance, and whether it will stay. Record the demos with the same warehouse: agvmarl
# dagger --set env.observation=loads --set env.agent_order=leaders-oldest ...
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
eval_unstick_after: 2
bc_steps: 3000
bc_batch: 256
bc_lr: 0.001
bc_coef: 0.5
bc_anneal_env_steps: 300000
env:
  observation: loads
  agent_order: leaders-oldest
