"""Batch-RL algorithms, each module mapping to its paper's pseudo-code."""
