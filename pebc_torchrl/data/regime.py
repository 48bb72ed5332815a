"""The reward regime of a labelled dataset: how large the imitation term is against the event costs.

The method's reward is r = w_imitation r_imitation + w_event r_event with r_imitation = -D, D the mean
squared waypoint distance (m^2) between the behaviour's plan and the pseudo-expert's. Whether the
critic learns "drive safely" or "end the episode" depends on the balance of the two over the
discount horizon. :func:`reward_regime` measures it per behaviour policy:

- ``imitation_share``: sum over transitions of |G_imitation| / (|G_imitation| + |G_event|), with G
  the discounted return-to-go within the rollout (gamma, default 0.9): the share of the values a
  critic learns that comes from the imitation term, in [0, 1];
- ``ending_cheaper``: share of transitions whose imitation return-to-go alone is below the collision
  cost (w_event C_collision): from there, crashing at once would have cost the critic less than
  driving on as the behaviour did;
- ``d_p50``, ``d_p90``, ``d_p99``: quantiles of D (m^2), and ``d_mean``;
- ``pe_stop``: share of transitions whose pseudo-expert action is the stop prototype;
  ``pe_backwards``: whose pseudo-expert trajectory ends behind the ego (last waypoint x < 0);
  ``pe_extrapolated``: whose pseudo-expert future runs past the end of the expert log (completed
  by constant-velocity extrapolation);
- ``event_rate``: terminal events per transition.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"rollout_id": torch.tensor([0, 0, 0]), "frame": torch.tensor([0, 1, 2]),
    ...                  "behavior_id": torch.zeros(3, dtype=torch.long),
    ...                  "next": {"reward_imitation": torch.tensor([[-1.0], [-1.0], [-1.0]]),
    ...                           "reward_event": torch.tensor([[0.0], [0.0], [-10.0]])}}, [3])
    >>> returns = discounted_returns(td, ("next", "reward_event"), gamma=0.5)
    >>> returns.tolist()
    [-2.5, -5.0, -10.0]
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from pebc_torchrl.defaults import DEFAULT_GAMMA
from pebc_torchrl.envs.events import Event

__all__ = ["dataset_summary", "discounted_returns", "regime_by_behaviour", "reward_regime", "summary_table"]


def discounted_returns(transitions: TensorDictBase, key, *, gamma: float) -> torch.Tensor:
    """Discounted return-to-go of ``key`` [N] or [N, 1] within each rollout (``rollout_id``, ordered by ``frame``)."""
    values = transitions.get(key).reshape(-1).to(torch.float64)
    rollout = transitions.get("rollout_id").reshape(-1)
    frame = transitions.get("frame").reshape(-1)
    order = torch.argsort(rollout * (int(frame.max()) + 1 if frame.numel() else 1) + frame)
    sorted_rollout = rollout[order]
    _, start_index, counts = torch.unique_consecutive(sorted_rollout, return_inverse=True, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    position = torch.arange(values.numel()) - starts[start_index]
    table = torch.zeros(counts.numel(), int(counts.max()) + 1 if counts.numel() else 1, dtype=torch.float64)
    table[start_index, position] = values[order]
    returns = torch.zeros_like(table)
    running = torch.zeros(table.shape[0], dtype=torch.float64)
    for column in range(table.shape[1] - 1, -1, -1):  # the rollouts' padding is 0: it adds nothing
        running = table[:, column] + gamma * running
        returns[:, column] = running
    out = torch.empty_like(values)
    out[order] = returns[start_index, position]
    return out.to(torch.float32)


def _quantile(x: torch.Tensor, q: float) -> float:
    return float(torch.quantile(x.to(torch.float64), q)) if x.numel() else float("nan")


@torch.no_grad()
def reward_regime(
    transitions: TensorDictBase,
    *,
    w_imitation: float,
    w_event: float,
    c_collision: float,
    stop_action: int | None,
    extrapolated: torch.Tensor,
    gamma: float = DEFAULT_GAMMA,
    names: list[str] | None = None,
) -> dict[str, dict[str, float]]:
    """The regime fields (module docstring) per behaviour of labelled ``transitions``.

    ``extrapolated`` (bool [N]) marks the transitions whose pseudo-expert future passes the log end;
    ``stop_action`` is the stop prototype's index (``None`` when the vocabulary has none).
    """
    imitation = discounted_returns(transitions, ("next", "reward_imitation"), gamma=gamma) * w_imitation
    event = discounted_returns(transitions, ("next", "reward_event"), gamma=gamma) * w_event
    distance = -transitions.get(("next", "reward_imitation")).reshape(-1)
    final = transitions.get("pseudo_expert_traj")[:, -1]
    expert_action = transitions.get("pseudo_expert_action").reshape(-1)
    events = transitions.get(("next", "event")).reshape(-1)
    behavior = transitions.get("behavior_id").reshape(-1)
    out = {}
    for b in torch.unique(behavior).tolist():
        mask = behavior == b
        g_imitation, g_event = imitation[mask].abs().sum(), event[mask].abs().sum()
        d = distance[mask]
        name = names[b] if names is not None and b < len(names) else str(b)
        out[name] = {
            "imitation_share": float(g_imitation / (g_imitation + g_event)) if g_imitation + g_event > 0 else 0.0,
            "ending_cheaper": float((imitation[mask] < w_event * c_collision).float().mean()),
            "d_p50": _quantile(d, 0.5),
            "d_p90": _quantile(d, 0.9),
            "d_p99": _quantile(d, 0.99),
            "d_mean": float(d.mean()),
            "pe_stop": float((expert_action[mask] == stop_action).float().mean()) if stop_action is not None else 0.0,
            "pe_backwards": float((final[mask, 0] < 0).float().mean()),
            "pe_extrapolated": float(extrapolated[mask].float().mean()),
            "event_rate": float((events[mask] != 0).float().mean()),
        }
    return out


def regime_by_behaviour(summaries: dict[str, dict[str, dict]]) -> dict[str, dict[str, float]]:
    """One row per behaviour policy from the summaries of several datasets (``{dataset: summary}``, each
    :meth:`~pebc_torchrl.data.OfflineDataset.summary`): every value the transition-weighted mean over the
    datasets that hold that behaviour (a behaviour's rollouts in two mixtures differ only by their draws),
    with ``datasets``, the count. Pass datasets labelled alike: the regime depends on the reward weights.

    Examples:
        >>> a = {"vad:0.2": {"transitions": 30, "event_rate": 0.01}, "random": {"transitions": 10, "event_rate": 0.1}}
        >>> b = {"vad:0.2": {"transitions": 10, "event_rate": 0.03}}
        >>> rows = regime_by_behaviour({"a": a, "b": b})
        >>> round(rows["vad:0.2"]["event_rate"], 3), rows["vad:0.2"]["datasets"], rows["random"]["datasets"]
        (0.015, 2, 1)
    """
    grouped: dict[str, list[dict]] = {}
    for summary in summaries.values():
        for behaviour, values in summary.items():
            grouped.setdefault(behaviour, []).append(values)
    rows = {}
    for behaviour, entries in grouped.items():
        weights = [float(e.get("transitions", 1)) for e in entries]
        keys = [k for k in entries[0] if all(isinstance(e.get(k), (int, float)) for e in entries)]
        rows[behaviour] = {k: sum(w * float(e[k]) for w, e in zip(weights, entries)) / sum(weights) for k in keys}
        rows[behaviour]["datasets"] = len(entries)
    return dict(sorted(rows.items()))


def dataset_summary(dataset, *, gamma: float = DEFAULT_GAMMA, chunk_size: int = 65_536) -> dict[str, dict[str, float]]:
    """Per behaviour policy of an :class:`~pebc_torchrl.data.OfflineDataset`: transitions, rollouts, mean rollout
    length (decisions), event rates per rollout and, for a labelled dataset, its reward regime (:func:`reward_regime`:
    the imitation share of the discounted return at ``gamma``, quantiles of D, pseudo-expert stop /
    backwards / extrapolated shares, events per transition)."""
    dataset.require(("behavior_id", ("next", "event")), "the per-behaviour summary")
    names = dataset.metadata.get("behaviors") or []
    behavior = dataset.transitions["behavior_id"]
    rollout = dataset.transitions["rollout_id"]
    event = dataset.transitions["next", "event"].reshape(-1)
    done = dataset.transitions["next", "done"].reshape(-1)
    out = {}
    for b in torch.unique(behavior).tolist():
        mask = behavior == b
        rollouts = int(torch.unique(rollout[mask]).numel())
        ends = event[mask & done]
        name = names[b] if b < len(names) else str(b)
        out[name] = {
            "transitions": int(mask.sum()),
            "rollouts": rollouts,
            "mean_rollout_length": float(mask.sum()) / max(rollouts, 1),
            "collision_rate": float((ends == Event.COLLISION).sum()) / max(rollouts, 1),
            "off_road_rate": float((ends == Event.OFF_ROAD).sum()) / max(rollouts, 1),
            "off_route_rate": float((ends == Event.OFF_ROUTE).sum()) / max(rollouts, 1),
        }
    if dataset.labelled:
        weights = {"w_imitation": 0.1, "w_event": 1.0, "c_collision": -10.0, **dataset.metadata.get("reward", {})}
        pe = dataset.pseudo_expert()
        extrapolated = (
            torch.cat(
                [
                    pe(
                        dataset.transitions["scene_id"][i : i + chunk_size],
                        dataset.transitions["ego_pose"][i : i + chunk_size],
                    ).extrapolated
                    for i in range(0, len(dataset), chunk_size)
                ]
            )
            if len(dataset)
            else torch.zeros(0)
        )
        stop = 0 if bool((dataset.vocabulary.prototypes[0] == 0).all()) else None
        keys = [
            "rollout_id",
            "frame",
            "behavior_id",
            "pseudo_expert_action",
            "pseudo_expert_traj",
            ("next", "reward_imitation"),
            ("next", "reward_event"),
            ("next", "event"),
        ]
        regime = reward_regime(
            dataset.transitions.select(*keys),
            w_imitation=weights["w_imitation"],
            w_event=weights["w_event"],
            c_collision=weights["c_collision"],
            stop_action=stop,
            extrapolated=extrapolated,
            gamma=gamma,
            names=names,
        )
        for name, values in regime.items():
            out[name].update(values)
    return out


def summary_table(dataset) -> str:
    """:func:`dataset_summary` as a table, with a column per event that the dataset's world has (``World.EVENTS``)."""
    summary = dataset_summary(dataset)
    regime = dataset.labelled
    events = _world_events(dataset)
    rows = [
        "| behaviour | transitions | rollouts | mean length | "
        + " | ".join(e.replace("_", "-") for e in events)
        + " |"
        + (
            " imitation share | ending cheaper | D p50 / p90 / p99 (m^2) | PE stop | PE backwards | "
            "PE extrapolated | events / step |"
            if regime
            else ""
        ),
        "|---|---:|---:|---:|" + "---:|" * len(events) + ("---:|" * 7 if regime else ""),
    ]
    for name, s in summary.items():
        row = (
            f"| {name} | {s['transitions']} | {s['rollouts']} | {s['mean_rollout_length']:.2f} | "
            + "".join(f"{s[f'{e}_rate']:.3f} | " for e in events)
        ).rstrip()
        if regime:
            row += (
                f" {s['imitation_share']:.3f} | {s['ending_cheaper']:.3f} | {s['d_p50']:.1f} / "
                f"{s['d_p90']:.1f} / {s['d_p99']:.1f} | {s['pe_stop']:.3f} | {s['pe_backwards']:.3f} | "
                f"{s['pe_extrapolated']:.3f} | {s['event_rate']:.4f} |"
            )
        rows.append(row)
    return "\n".join(rows)


def _world_events(dataset) -> tuple[str, ...]:
    # a dataset of no registered world (or of one whose dependencies are missing) shows every event
    from pebc_torchrl.envs.world import get_world

    try:
        return get_world(dataset.world).EVENTS
    except (ImportError, ValueError):
        return ("collision", "off_road", "off_route")
