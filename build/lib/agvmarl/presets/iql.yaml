# Independent Q-learning: each AGV learns from its own reward, no mixer (SPEC §8).
mixer: none
w_global: 0.0
w_local: 1.0
