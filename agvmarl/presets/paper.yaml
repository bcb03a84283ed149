# Placeholder, tuned below.
total_steps: 3000
