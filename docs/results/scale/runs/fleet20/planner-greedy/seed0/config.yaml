study: scale
controller: planner:greedy
source: planner:greedy
trained_on: ''
layout: docs/results/scale/layouts/fleet20.txt
agvs: 20
generator:
  block_rows: 5
  block_cols: 6
  stations: 2
  chargers: 20
  seed: 0
seed: 0
episodes: 5
episode_seeds:
- 999000000
- 999000004
steps: 500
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
  state_size: null
  view_size: 9
