# Value decomposition: Q_tot is the sum of the agents' Q, trained on the team reward.
mixer: vdn
w_global: 1.0
w_local: 0.0
