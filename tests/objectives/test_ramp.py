"""ActorWeightRamp against the formula of its docstring, evaluated independently with numpy in float128/longdouble."""

import math

import numpy as np
import pytest
from support import td0_loss
from torchrl.objectives import SoftUpdate

from pebc_torchrl import ActorWeightRamp
from pebc_torchrl.objectives.ramp import actor_weight


def formula(t, w_base=10.0, w_max=1.0, w_init=1e-4, rho=1.0004):
    # Direct power in extended precision, saturated; no overflow handling needed below t ~ 1e6,
    # and past saturation the ramp is w_base * w_max by definition.
    growth = np.power(np.longdouble(rho), np.longdouble(t)) if t < 1e6 else np.longdouble(np.inf)
    return float(w_base * min(np.longdouble(w_max), w_max * w_init * growth))


@pytest.mark.parametrize("t", [0, 1, 1000, 23030, 10_000_000])
def test_values_match_formula(t):
    assert actor_weight(t) == pytest.approx(formula(t), rel=1e-9)


def test_saturates_between_23025_and_23030():
    # w_init * rho^t reaches 1 at t = ln(1e4) / ln(1.0004) ~ 23030.0
    t_star = math.log(1e4) / math.log(1.0004)
    assert actor_weight(math.floor(t_star)) < 10.0
    assert actor_weight(math.ceil(t_star)) == 10.0


def test_other_hyperparameters():
    kwargs = dict(w_base=2.0, w_max=0.5, w_init=0.01, rho=1.01)
    for t in (0, 10, 100, 1000):
        assert actor_weight(t, **kwargs) == pytest.approx(formula(t, **kwargs), rel=1e-9)


def test_ramp_writes_the_loss_buffer(make_network):
    loss = td0_loss(make_network())
    SoftUpdate(loss, tau=0.01)
    assert loss.actor_weight.item() == 1.0  # no ramp: constant weight 1
    ramp = ActorWeightRamp(loss)
    assert loss.actor_weight.item() == pytest.approx(formula(0), rel=1e-6)
    for expected_step in (1, 2, 3):
        ramp.step()
        assert ramp.num_steps == expected_step
        assert loss.actor_weight.item() == pytest.approx(formula(expected_step), rel=1e-6)
    ramp.step(10_000_000)
    assert loss.actor_weight.item() == 10.0 and math.isfinite(ramp.weight)


def test_bad_arguments(make_network):
    loss = td0_loss(make_network())
    SoftUpdate(loss, tau=0.01)
    for kwargs in ({"rho": 0.0}, {"w_init": -1.0}, {"w_max": float("nan")}):
        with pytest.raises(ValueError):
            ActorWeightRamp(loss, **kwargs)
    with pytest.raises(ValueError, match="num_steps"):
        ActorWeightRamp(loss).step(-1)
    with pytest.raises(TypeError, match="actor_weight"):
        ActorWeightRamp(object())
