"""Shared building blocks: features, seeding, progress bars, plots, evaluation."""
