planner: pibt
planner_options: {}
layout: small
seed: 0
episodes: 20
episode_seeds:
- 0
- 19
env:
  n_agents: null
  station_capacity: null
  pick_steps: 3
  max_steps: 500
  agent_order: random
  idle: stay
  observation: paper
  reward: paper
  state: visits
  state_size: 20
  view_size: 9
