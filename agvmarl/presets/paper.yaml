# The paper's experiment at CPU scale: 4000 training steps (one gradient update each, on 32
# chunks of 50 transitions with 20 steps of burn-in), evaluated every 10 steps on 5 greedy
# episodes (SPEC §8). About 20-30 min on `small` and 30-45 min on `large` per run, two runs
# sharing 2 CPU cores.
total_steps: 4000
epsilon_anneal_steps: 50000
checkpoint_every: 500
# The PPO learners' budget (environment steps), evaluated every 100,000: about 25-40 min
# per run on one core (~3,300 env steps per CPU second on `small`, BENCHMARKS.md).
total_env_steps: 5000000
