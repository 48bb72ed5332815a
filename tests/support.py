"""Helpers the tests import (``from support import ...``); fixtures live in conftest.py."""
from torchrl.objectives import ValueEstimators

from pebc_torchrl import PEBCLoss


def td0_loss(network, **kwargs) -> PEBCLoss:
    """``PEBCLoss(network, **kwargs)`` with its TD(0) estimator at gamma 0.9 (a loss without one warns)."""
    return PEBCLoss(network, **kwargs).make_value_estimator(ValueEstimators.TD0, gamma=0.9)
