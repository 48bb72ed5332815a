"""At the hazards of the data: does the critic rank avoiding above the pseudo-expert, and does the actor follow it?

The decision states are the states along each avoiding plan's replay, before the log meets the hazard, where the
plan's action differs from the pseudo-expert's (:func:`decision_states`). At each, two actions: the plan's a_avoid
and the pseudo-expert's a_E. Their true worth in the world (it replays its logs, so it is computed exactly, not
sampled): G_avoid(s), the plan's discounted return-to-go from s, and G_E(s), the return of following the
pseudo-expert from s (it drives into the hazard). A trained network's view (:func:`q_gap`):

    gap_Q(s) = Q(s, a_avoid) - Q(s, a_E)        gap_MC(s) = G_avoid(s) - G_E(s)

and its policy's pi(a_avoid | s), pi(a_E | s). gap_MC is the worth of the whole plan; a TD critic estimates the
value of its own policy, Q^pi, whose reference is gap_MC_pi = G(a_avoid, then pi) - G(a_E, then pi), computed the
same way by rolling the trained greedy policy out in the world (:func:`policy_returns`). A critic that is wrong has
sign(gap_Q) != sign(gap_MC_pi); a critic right about a policy that returns to the log after one swerving step has
gap_Q < 0 < gap_MC (avoiding is worth it only if the policy keeps avoiding); an actor that ignores a right critic
puts little mass on a_avoid where gap_Q > 0.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> states = TensorDict({"observation": torch.eye(2), "avoid_action": torch.tensor([1, 0]),
    ...                      "expert_action": torch.tensor([0, 1]), "return_avoid": torch.tensor([-2.0, -3.0]),
    ...                      "return_expert": torch.tensor([-6.0, -1.0])}, batch_size=[2])
    >>> outputs = {"action_value": torch.tensor([[0.0, 1.0], [0.5, 0.0]]), "logits": torch.zeros(2, 2)}
    >>> gaps = gap_summary(states, outputs)
    >>> gaps["gap_q"], gaps["gap_mc"], gaps["sign_agrees"], gaps["pi_avoid"]
    (0.75, 1.0, 0.5, 0.5)
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import step_mdp

from pebc_torchrl.envs import ToyDrivingEnv
from pebc_torchrl.envs.suites import KEYFRAME_STRIDE, Suite, hazard_meeting_ticks
from pebc_torchrl.pseudo_expert import PseudoExpert
from pebc_torchrl.study.plan_search import PlanReward, plan_rows
from pebc_torchrl.vocabulary import ActionVocabulary

__all__ = ["decision_states", "gap_summary", "network_of", "policy_returns", "q_gap"]


@torch.no_grad()
def _follow_expert(env: ToyDrivingEnv, expert: PseudoExpert, state: dict, reward: PlanReward) -> torch.Tensor:
    """The discounted return of following the pseudo-expert from each row of ``state`` to the episode's end."""
    n = state["pose"].shape[0]
    total, discount, done = torch.zeros(n), 1.0, state["finished"].clone()
    for _ in range(env.suite.max_ticks // KEYFRAME_STRIDE + 2):
        if bool(done.all()):
            break
        action = expert(state["scene"], state["pose"]).action
        state, event, finished = env.advance(state, action)
        step = reward.step_reward(distance=torch.zeros(n), event=event)  # D(a_E, a_E) = 0
        total = total + torch.where(done, 0.0, discount * step)
        discount *= reward.gamma
        done = done | finished
    return total


@torch.no_grad()
def decision_states(
    suite: Suite, vocabulary: ActionVocabulary, plans: dict[int, list[int]], *, reward: PlanReward | None = None
) -> TensorDict:
    """[M] decision states of the plans' replays from each scene's first start (see the module docstring):
    ``observation``, ``scene``, ``decision``, ``avoid_action``, ``expert_action``, ``return_avoid``,
    ``return_expert``. ``reward``: the paper's by default."""
    reward = reward or PlanReward()
    scenes = torch.tensor(sorted(plans))
    n = len(scenes)
    env = ToyDrivingEnv(suite, vocabulary=vocabulary, batch_size=(n,))
    expert = PseudoExpert(suite.keyframe_poses, suite.num_frames, vocabulary)
    meeting = hazard_meeting_ticks(suite)[scenes]
    table = plan_rows(plans, scenes)
    width = table.shape[1]
    td = env.reset(TensorDict(scene_id=scenes, start_frame=torch.zeros(n, dtype=torch.long), batch_size=[n]))
    alive = torch.ones(n, dtype=torch.bool)
    records, rewards = [], []
    for decision in range(width):
        state = env.snapshot()
        a_e = expert(td["scene_id"], td["ego_pose"]).action
        action = torch.where(table[:, decision] >= 0, table[:, decision], a_e)
        records.append(
            {
                "observation": td["observation"].clone(),
                "state": state,
                "expert_action": a_e,
                "avoid_action": action,
                "alive": alive.clone(),
                "tick": state["tick"].clone(),
            }
        )
        td["action"] = action
        td = env.step(td)
        event = td["next", "event"]
        rewards.append(
            torch.where(alive, reward.step_reward(distance=vocabulary.distance(action, a_e), event=event), 0.0)
        )
        alive = alive & ~td["next", "done"].squeeze(-1)
        if not alive.any():
            break
        td = step_mdp(td)
    steps = torch.stack(rewards, 1)  # [n, D]
    to_go = torch.zeros_like(steps)
    running = torch.zeros(n)
    for d in range(steps.shape[1] - 1, -1, -1):
        running = steps[:, d] + reward.gamma * running
        to_go[:, d] = running
    chosen = []
    for d, record in enumerate(records):
        keep = record["alive"] & (record["tick"] < meeting) & (record["avoid_action"] != record["expert_action"])
        if keep.any():
            rows = keep.nonzero().squeeze(-1)
            state = {k: v[rows] for k, v in record["state"].items()}
            chosen.append(
                TensorDict(
                    {
                        "observation": record["observation"][rows],
                        "scene": scenes[rows],
                        "decision": torch.full((len(rows),), d),
                        "avoid_action": record["avoid_action"][rows],
                        "expert_action": record["expert_action"][rows],
                        "return_avoid": to_go[rows, d],
                        "return_expert": _follow_expert(env, expert, state, reward),
                        "snapshot": TensorDict(state, batch_size=[len(rows)]),
                    },
                    batch_size=[len(rows)],
                )
            )
    return torch.cat(chosen, 0)


@torch.no_grad()
def policy_returns(
    policy: TensorDictModuleBase,
    states: TensorDict,
    suite: Suite,
    vocabulary: ActionVocabulary,
    *,
    reward: PlanReward | None = None,
) -> dict[str, torch.Tensor]:
    """The discounted returns of taking the avoiding action, and of taking the pseudo-expert's, at each of ``states``
    (:func:`decision_states`, their ``snapshot``) and then following ``policy`` (a greedy TensorDict policy reading
    ``observation``, writing ``action``) to the episode's end: what a TD critic of that policy estimates, Q^pi.
    Returns ``return_avoid_pi`` and ``return_expert_pi`` [M]."""
    reward = reward or PlanReward()
    n = len(states)
    env = ToyDrivingEnv(suite, vocabulary=vocabulary, batch_size=(1,))
    expert = PseudoExpert(suite.keyframe_poses, suite.num_frames, vocabulary)
    snapshot = {key: value.repeat(2, *([1] * (value.ndim - 1))) for key, value in states["snapshot"].items()}
    first = torch.cat([states["avoid_action"], states["expert_action"]])
    total, discount = torch.zeros(2 * n), 1.0
    done = snapshot["finished"].clone()
    for decision in range(suite.max_ticks // KEYFRAME_STRIDE + 2):
        if bool(done.all()):
            break
        a_e = expert(snapshot["scene"], snapshot["pose"]).action
        if decision == 0:
            action = first
        else:
            action = policy(env.observe(snapshot).select("observation"))["action"].reshape(-1)
        snapshot, event, finished = env.advance(snapshot, action)
        step = reward.step_reward(distance=vocabulary.distance(action, a_e), event=event)
        total = total + torch.where(done, 0.0, discount * step)
        discount *= reward.gamma
        done = done | finished
    return {"return_avoid_pi": total[:n], "return_expert_pi": total[n:]}


def gap_summary(states: TensorDict, outputs: dict[str, torch.Tensor]) -> dict[str, float]:
    """Means over ``states`` (:func:`decision_states`) of gap_Q, gap_MC, sign agreement, pi(a_avoid), pi(a_E), and
    the same of pi(a_avoid) where gap_Q > 0, from a network's ``outputs`` (``action_value`` [M, K] and, where it has
    an actor, ``logits`` [M, K]) at their observations."""
    avoid, expert = states["avoid_action"].unsqueeze(-1), states["expert_action"].unsqueeze(-1)
    q = outputs["action_value"]
    gap_q = (q.gather(-1, avoid) - q.gather(-1, expert)).squeeze(-1)
    gap_mc = states["return_avoid"] - states["return_expert"]
    out = {
        "states": len(states),
        "gap_q": float(gap_q.mean()),
        "gap_mc": float(gap_mc.mean()),
        "sign_agrees": float(((gap_q > 0) == (gap_mc > 0)).float().mean()),
        "q_prefers_avoid": float((gap_q > 0).float().mean()),
        "mc_prefers_avoid": float((gap_mc > 0).float().mean()),
    }
    if "return_avoid_pi" in states.keys():
        gap_pi = states["return_avoid_pi"] - states["return_expert_pi"]
        out.update(
            gap_mc_pi=float(gap_pi.mean()),
            mc_pi_prefers_avoid=float((gap_pi > 0).float().mean()),
            sign_agrees_pi=float(((gap_q > 0) == (gap_pi > 0)).float().mean()),
        )
    if "logits" in outputs:
        pi = outputs["logits"].softmax(-1)
        pi_avoid, pi_expert = pi.gather(-1, avoid).squeeze(-1), pi.gather(-1, expert).squeeze(-1)
        right = gap_q > 0
        out.update(
            pi_avoid=float(pi_avoid.mean()),
            pi_expert=float(pi_expert.mean()),
            pi_avoid_where_q_prefers=float(pi_avoid[right].mean()) if right.any() else None,
        )
    return out


@torch.no_grad()
def q_gap(network: TensorDictModuleBase, states: TensorDict) -> dict[str, float]:
    """:func:`gap_summary` of ``network`` (writes ``action_value`` and, an actor-critic, ``logits``) at ``states``."""
    td = network(TensorDict({"observation": states["observation"]}, batch_size=states.batch_size))
    return gap_summary(states, {k: td[k] for k in ("action_value", "logits") if k in td.keys()})


def network_of(checkpoint: str) -> TensorDictModuleBase:
    """The trained network of a run's checkpoint (``logits`` and ``action_value``), in eval mode."""
    from pebc_torchrl.training.checkpoint import config_of, load_checkpoint
    from pebc_torchrl.training.networks import make_network

    state = load_checkpoint(checkpoint)
    vocabulary = ActionVocabulary(state["vocabulary"], dt=float(state.get("vocabulary_dt", 0.5)))
    network = make_network(config_of(state, checkpoint), vocabulary, obs_dim=int(state["obs_dim"]))
    network.load_state_dict(state["network"])
    return network.eval()
