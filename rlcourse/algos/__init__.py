"""Algorithms: one module per algorithm, in the order of its pseudocode."""
