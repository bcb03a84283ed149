# VDN plus the paper's local loss on each AGV's own reward.
mixer: vdn
w_global: 1.0
w_local: 1.0
