study: scale
controller: qmix-local
source: docs/controllers/large-qmix-local-seed0
trained_on: large
layout: docs/results/scale/layouts/fleet100.txt
agvs: 100
generator:
  block_rows: 13
  block_cols: 14
  stations: 10
  chargers: 100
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
