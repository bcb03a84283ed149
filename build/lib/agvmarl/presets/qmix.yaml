# QMIX: monotonic mixing network with hypernetworks of the state, team reward only.
mixer: qmix
w_global: 1.0
w_local: 0.0
