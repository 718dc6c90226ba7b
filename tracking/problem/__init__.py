"""The problem: scenarios and their generator, references, the dynamics and cost, metrics.
It knows no plant and no controller."""
