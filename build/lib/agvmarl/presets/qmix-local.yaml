# The paper's algorithm: QMIX's global loss plus the sum of the agents' local losses (eq. 4).
mixer: qmix
w_global: 1.0
w_local: 1.0
