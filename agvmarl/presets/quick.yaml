# A few minutes on a laptop CPU: enough to see deliveries rise on `small`.
total_steps: 300
epsilon_anneal_steps: 20000
learning_starts: 16
checkpoint_every: 100
