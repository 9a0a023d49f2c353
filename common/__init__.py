"""Plumbing shared by the StepScorer scripts: env factory, networks, checkpoints, evaluation, metrics.

The algorithms themselves live in the top-level scripts (ppo_baseline.py, ppo_prm.py, train_teacher.py).
"""
