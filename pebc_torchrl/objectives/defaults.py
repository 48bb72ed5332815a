"""Defaults every objective shares."""

DEFAULT_GAMMA = 0.9  # the paper's discount (0.5 s decisions: a 5 s horizon)
