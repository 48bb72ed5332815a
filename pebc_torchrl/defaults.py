"""The paper's defaults that more than one layer reads (the losses, the datasets' reward regime, the training
config), kept below them all so that none imports another's layer for a number.

Examples:
    >>> DEFAULT_GAMMA
    0.9
"""

DEFAULT_GAMMA = 0.9  # the paper's discount (0.5 s decisions: a 5 s horizon)
