# About a minute on one CPU core (`small`): enough to see deliveries rise.
total_steps: 300
epsilon_anneal_steps: 20000
learning_starts: 16
checkpoint_every: 100
# The PPO learners' budget (environment steps): about 1-2 min on one core.
total_env_steps: 200000
