"""Experiments of the paper: sweeps, learning curves with confidence bands, heat maps,
replays and a report. This layer reads only run directories (docs/ARCHITECTURE.md); the
learners and planners are imported lazily, when a command needs them.
"""
