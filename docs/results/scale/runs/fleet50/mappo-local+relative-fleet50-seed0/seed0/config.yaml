study: scale
controller: mappo-local+relative
source: docs/controllers/fleet50-mappo-local+relative-seed0
trained_on: fleet50
layout: docs/results/scale/layouts/fleet50.txt
agvs: 50
generator:
  block_rows: 9
  block_cols: 10
  stations: 5
  chargers: 50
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
  observation: relative
  reward: paper
  state: visits
  state_size: null
  view_size: 9
