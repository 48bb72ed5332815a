"""PEBC's exact fixed point: its actor maximiser against a brute force, its conditions against PEBCLoss's own
gradients, and PEBCLoss trained (a plain loop, and train()) against it on three MDPs."""

import itertools

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives import SoftUpdate, ValueEstimators

from pebc_torchrl import PEBCLoss
from pebc_torchrl.exact import (
    MDPS,
    actor_maximiser,
    disjoint_union,
    lanes,
    pebc_fixed_point,
    policy_outcomes,
    train_tabular,
)
from pebc_torchrl.modules import TabularActorCritic

UNION = disjoint_union(*(make() for make in MDPS.values()))  # the three MDPs in one table, trained at once


def _simplex(k: int, steps: int = 200):
    for i, j in itertools.product(range(steps + 1), repeat=2):
        if i + j <= steps:
            yield [i / steps, j / steps, (steps - i - j) / steps][:k]


def test_actor_maximiser_against_a_grid_search():
    generator = torch.Generator().manual_seed(0)
    q = torch.randn(12, 3, generator=generator, dtype=torch.float64)
    expert = torch.randint(3, (12,), generator=generator)
    grid = torch.tensor(list(_simplex(3)), dtype=torch.float64).clamp_min(1e-12)
    for alpha in (0.05, 0.3, 2.0):
        exact = actor_maximiser(q, expert, alpha)
        for s in range(12):
            objective = grid @ q[s] + alpha * grid[:, expert[s]].log()
            best = grid[objective.argmax()]
            exact_objective = exact[s] @ q[s] + alpha * exact[s, expert[s]].clamp_min(1e-12).log()
            assert exact_objective >= objective.max() - 1e-9
            assert (exact[s] - best).abs().max() < 0.02


def _loss_at(mdp, answer, **kwargs):
    """PEBCLoss on a table holding the fixed point: logits = log pi, Q (a large negative for -inf)."""
    table = TabularActorCritic(mdp.num_states, mdp.num_actions)
    with torch.no_grad():
        table.logits.copy_(answer.pi.clamp_min(1e-30).log().float())
        table.action_value.copy_(answer.q.clamp_min(-1e4).float())
    network = TensorDictModule(table, in_keys=["observation"], out_keys=["logits", "action_value"])
    loss = PEBCLoss(network, **kwargs).make_value_estimator(ValueEstimators.TD0, gamma=mdp.gamma)
    SoftUpdate(loss, tau=0.5)  # the target network is the table itself (copied at construction), never stepped
    return loss, table


@pytest.mark.parametrize(
    "options", [dict(alpha=0.1), dict(alpha=1.0, normalize_rl=True), dict(alpha=0.1, cql_weight=5.0), dict(alpha=0.0)]
)
def test_pebc_loss_is_stationary_at_the_fixed_point(options):
    """The derivation against the code: at the computed fixed point PEBCLoss's own gradients vanish (the target
    network equal to the online one), in the logits of every state and in Q on every pair of the data."""
    # offline: no action 2 (the lanes' stop) but where it is the pseudo-expert's
    missing = UNION.never(2) & (UNION.pseudo_expert != 2).unsqueeze(-1) if "cql_weight" in options else None
    counts = UNION.counts(missing)
    answer = pebc_fixed_point(UNION, counts=counts, **options)
    loss, table = _loss_at(UNION, answer, **options)
    out = loss(UNION.transitions(missing))
    (out["loss_critic"] + out["loss_actor"] + out["loss_bc"]).backward()
    seen = counts > 0
    assert table.action_value.grad[seen].abs().max() < 1e-5
    assert table.logits.grad[~UNION.terminal].abs().max() < 1e-5


def _check(trained, answer, mdp, pi_tolerance, q_tolerance, seen=None):
    decision = ~mdp.terminal
    assert torch.equal(trained.pi.argmax(-1)[decision], answer.greedy[decision])
    assert (trained.pi - answer.pi)[decision].abs().max() < pi_tolerance
    seen = decision.unsqueeze(-1).expand_as(answer.q) if seen is None else seen
    assert (trained.q - answer.q)[seen].abs().max() < q_tolerance


def test_trained_matches_the_paper_form_on_three_mdps():
    answer = pebc_fixed_point(UNION, alpha=0.1)
    _check(train_tabular(UNION, steps=400, alpha=0.1), answer, UNION, 0.02, 0.02)
    # where the pseudo-expert is wrong the RL term takes the policy away from it at the paper's alpha
    wrong = UNION.wrong_states
    assert (answer.greedy[wrong] != UNION.pseudo_expert[wrong]).float().mean() >= 0.5


def test_trained_matches_the_conservative_critic():
    answer = pebc_fixed_point(UNION, alpha=0.1, cql_weight=5.0)
    _check(train_tabular(UNION, steps=400, alpha=0.1, cql_weight=5.0), answer, UNION, 0.02, 0.02)


def test_unseen_stop_is_an_overestimate_that_the_conservative_critic_removes():
    """Offline: the data never stops. The table keeps Q(stop) at its initial 0, above every cost-only value (the
    stop's upper bound is -0.5 / (1 - gamma)), and the actor stops just before the hazard instead of changing lane;
    the conservative critic drives Q(stop) down and changes lane."""
    mdp = lanes()
    missing = mdp.never("stop")
    before = mdp.state_names.index("lane 0 col 2")
    plain = pebc_fixed_point(mdp, alpha=0.1, counts=mdp.counts(missing))
    trained = train_tabular(mdp, missing=missing, steps=500, alpha=0.1)
    _check(trained, plain, mdp, 0.02, 0.02)
    assert mdp.action_names[plain.greedy[before]] == "stop" and trained.q[before, 2] == 0.0
    assert policy_outcomes(mdp, plain.pi).goal == 0.0
    conservative = pebc_fixed_point(mdp, alpha=0.1, cql_weight=5.0, counts=mdp.counts(missing))
    assert mdp.action_names[conservative.greedy[before]] == "change"
    assert policy_outcomes(mdp, conservative.pi).goal > 0.9
    trained = train_tabular(mdp, missing=missing, steps=300, alpha=0.1, cql_weight=5.0)
    assert mdp.action_names[trained.pi[before].argmax()] == "change" and trained.q[before, 2] < -3.0


def test_train_matches_the_fixed_point_with_bc_outside_the_ramp(tmp_path):
    """Through train() (a dataset on disk, replay-buffer batches, the ramp): the BC term outside the ramp meets the
    ramp's full weight at the ratio alpha, so it has the paper's fixed point."""
    from pebc_torchrl.data import OfflineDataset
    from pebc_torchrl.training import resolve_config, train

    mdp = lanes()
    dataset = OfflineDataset.from_replay_buffer(
        mdp.transitions(), tmp_path / "ds", num_actions=mdp.num_actions, pseudo_expert_action="pseudo_expert_action"
    )
    cfg = resolve_config(
        "own",
        algo="pebc",
        dataset=str(dataset.path),
        network="tabular",
        alpha=0.1,
        normalize_rl=False,
        bc_outside_ramp=True,
        full_weight_at=200,
        gamma=mdp.gamma,
        lr=0.1,
        weight_decay=0.0,
        tau=0.2,
        steps=500,
        batch_size=len(dataset),
        heldout=0.0,
        out=str(tmp_path),
        log_every=250,
        checkpoint_every=500,
    )
    result = train(cfg, progress=False)
    table = torch.load(result.run_dir / "checkpoint.pt", weights_only=False)["network"]
    trained = type(train_tabular(mdp, steps=1))(
        table["module.logits"].double().softmax(-1), table["module.action_value"].double()
    )
    _check(trained, pebc_fixed_point(mdp, alpha=0.1), mdp, 0.02, 0.02)
