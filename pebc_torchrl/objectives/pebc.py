"""PEBC: pseudo-expert regularised offline actor-critic over a discrete trajectory vocabulary.

Paper: Noguchi & Yamamoto, "Pseudo-Expert Regularized Offline RL for End-to-End Autonomous
Driving in Photorealistic Closed-Loop Environments", CVPR 2026 Findings (arXiv 2512.18662).

Every formula of the loss is in this file. Notation: pi = softmax(logits), Q the
online critic, pi' and Q' the target (EMA) network, d = terminated.

    y        = r + gamma * (1 - d) * V'(s')
    V'(s')   = sum_a pi'(a|s') Q'(s', a)                 target_value="expected" (default)
             = Q'(s', a'),  a' ~ pi'(.|s')               target_value="sampled" (paper's form)
    L_critic = mean_s (Q(s, a) - y)^2                    (y without gradient)
    A(s, a)  = Q(s, a) - sum_a' pi(a'|s) Q(s, a')        (without gradient)
    L_rl     = - mean_s sum_a pi(a|s) A(s, a) log pi(a|s)    actor_objective="expected" (default;
                                                              pi in the weight detached)
             = - mean_s A(s, a_pi) log pi(a_pi|s)            "sampled", a_pi ~ pi(.|s)
    L_bc     = - mean_s log pi(a_bc | s),  a_bc = a_E(s) ("pseudo_expert") or a ("behavior")
    output:    loss_critic = L_critic, loss_actor = w_actor * L_rl, loss_bc = w_actor * alpha * L_bc

Where this deviates from the paper's text, and why (the one list of departures; the docs render it):

1. Sign of the RL term. The paper writes the actor objective with ``+ A log pi``; that is the
   quantity to *maximise*, so the loss to minimise is its negative.
2. Expected forms by default. Over a vocabulary of K actions both expectations (the target
   value and the policy gradient) are exact sums, with the same expectation as the paper's
   single-sample forms and no sampling variance. The sampled forms are kept for fidelity (a test
   checks them by Monte Carlo against the exact forms).
3. ``w_actor`` multiplies both actor terms (the appendix's ramp scales the whole actor loss);
   it is a buffer of the loss (``actor_weight``, ``actor_weight_step``, saved in ``state_dict``) driven
   by :class:`~pebc_torchrl.objectives.ramp.ActorWeightRamp`, 1.0 when no ramp is used.

Options beyond the paper (off by default):

- ``normalize_rl=True``: L_rl / mean_s |sum_a pi(a|s) Q(s, a)| (the scale detached, its mean weighted as
  every term's: loss masks and priority weights), as TD3+BC
  (Fujimoto & Gu 2021) normalises its actor's Q term, so that alpha weighs the BC term against an
  RL term of order one whatever the reward scale.
- ``bc_weight=w``: L_bc weighted by a constant w instead of w_actor * alpha (the BC term outside the ramp, at
  its full weight w = w_base * w_max * alpha from the first update; only the RL term ramps), so that nothing
  but BC moves the actor while the critic is immature.
- ``cql_weight=c > 0``: a conservative critic, L_critic + c * mean_s (logsumexp_a Q(s, a) - Q(s, a_data))
  (CQL's penalty, Kumar et al. 2020), which pushes down the values of actions the data does not hold:
  the remedy for an out-of-support overestimate such as a stop the data never shows being punished.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey, unravel_key
from torch.compiler import is_compiling
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator, distance_loss
from torchrl.objectives.value import TD0Estimator, ValueEstimatorBase

from pebc_torchrl.defaults import DEFAULT_GAMMA
from pebc_torchrl.objectives.batch import action_index, check_ranges, check_transitions, get_key

__all__ = ["PEBCLoss"]

_BC_TARGETS = ("pseudo_expert", "behavior", None)
_ACTOR_OBJECTIVES = ("expected", "sampled", None)
_TARGET_VALUES = ("expected", "sampled")
_LOSS_FUNCTIONS = ("l2", "smooth_l1")
_REDUCTIONS = ("mean", "sum", "none")
_CHECK_INPUTS = ("first", "always", "never")


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"PEBCLoss: {name} must be one of {choices}, got {value!r}.")


class _Online(NamedTuple):
    """The online network's outputs on a batch, shared by the three terms of one forward."""

    logits: torch.Tensor
    action_value: torch.Tensor
    log_pi: torch.Tensor
    action: torch.Tensor
    bc_action: torch.Tensor


def _sample_index(log_probs: torch.Tensor) -> torch.Tensor:
    """One index per row of ``log_probs`` [..., K] drawn from softmax(log_probs) (Gumbel-max)."""
    exponential = torch.empty_like(log_probs).exponential_()
    return (log_probs - exponential.log()).argmax(-1)


class PEBCLoss(LossModule):
    """TorchRL loss of PEBC: TD critic, off-policy policy gradient and pseudo-expert BC.

    The formulas are in this module's docstring. One network, with a shared
    encoder, writes both ``logits`` [*B, K] and ``action_value`` [*B, K]; its EMA copy (the
    target network, made by ``convert_to_functional(..., create_target_params=True)``) gives the
    bootstrap value and is updated by :class:`torchrl.objectives.SoftUpdate`. Separate actor and
    critic networks are one ``TensorDictSequential`` of the two.

    Args:
        network (TensorDictModuleBase): reads the observation keys and writes ``logits`` and
            ``action_value`` (both [*B, K]).

    Keyword Args:
        alpha (float): weight of the BC term relative to the RL term. Defaults to ``0.1``.
        bc_target (str or None): ``"pseudo_expert"`` (BC toward ``pseudo_expert_action``),
            ``"behavior"`` (toward the dataset ``action``; the "standard BC" ablation) or ``None``
            (no BC term; ``loss_bc`` is 0). Defaults to ``"pseudo_expert"``.
        actor_objective (str or None): ``"expected"``, ``"sampled"`` or ``None`` (no RL term;
            ``loss_actor`` is 0, for the expert-BC baseline). Defaults to ``"expected"``.
        target_value (str): ``"expected"`` or ``"sampled"``. Defaults to ``"expected"``.
        loss_function (str): critic distance, ``"l2"`` or ``"smooth_l1"``. Defaults to ``"l2"``.
        reduction (str or None): ``"mean"`` (default when ``None``), ``"sum"`` or ``"none"``
            (per-sample losses of shape [*B]); diagnostics are always batch means.
        normalize_rl (bool): divide the RL term by the batch's mean |V_pi(s)| = |sum_a pi Q| (TD3+BC's
            normalisation; beyond the paper). Defaults to ``False``.
        bc_weight (float, optional): a constant weight of L_bc in place of ``w_actor * alpha`` (the BC term
            outside the ramp; beyond the paper). Defaults to ``None`` (the paper's ``w_actor * alpha``).
        cql_weight (float): weight c of the CQL penalty c (logsumexp_a Q(s,a) - Q(s,a_data)) added to the
            critic term (a conservative critic; beyond the paper). Defaults to ``0.0`` (none).
        check_inputs (str): when the values of a batch are checked (action indices in [0, K),
            finite rewards): ``"first"`` batch only (default), ``"always"`` or ``"never"``. These
            checks read the batch on the host, a synchronisation that stalls a GPU; they are
            skipped while ``torch.compile`` traces. Keys, shapes and dtypes are checked on every
            batch.

    Reduction is TorchRL's (:meth:`LossModule._reduce_loss`), for every term: a
    ``priority_weight`` entry (prioritized replay, ``use_prioritized_weights="auto"``) weights
    the per-sample losses as sum(w l) / sum(w), and the loss masks TorchRL writes
    (``loss_mask_key="auto"``: ``("collector", "mask")`` of a padded ``SliceSampler``,
    ``"shifted_valid"``) drop the masked samples. The terms can be called alone
    (:meth:`critic_loss`, :meth:`actor_loss`, :meth:`bc_loss`, each returning
    ``(loss, metadata)``), e.g. for separate actor and critic optimisers; ``forward`` composes
    them with one forward pass of the online network.

    Batch keys (rename with :meth:`set_keys`; the observation is the network's ``in_keys``): ``action``
    int64 [*B] or [*B, 1], or one-hot [*B, K] (TorchRL's ``GymEnv`` default; read as its argmax),
    ``pseudo_expert_action`` int64 (needed when ``bc_target="pseudo_expert"``),
    ``("next", "reward")`` float [*B, 1], ``("next", "terminated")`` and ``("next", "done")``
    bool [*B, 1], and the network's inputs at the root and under ``"next"``; a key of another dtype is a one-line
    ``TypeError``. Gamma is set with ``loss.make_value_estimator(ValueEstimators.TD0, gamma=...)``; a loss used
    without it warns once and takes the paper's 0.9 (TorchRL's losses default to 0.99). BC only
    (``actor_objective=None``) trains no critic: ``loss_critic`` is 0 without gradient, whatever the batch holds.

    Output (a ``TensorDict(batch_size=[])``): the differentiable ``loss_critic``, ``loss_actor``
    and ``loss_bc`` (their sum is the objective) and the detached diagnostics ``actor_weight``,
    ``td_error`` (mean (Q(s,a) - y)^2), ``q_value`` (mean Q(s,a)), ``target_value`` (mean y),
    ``entropy`` (mean entropy of pi), ``bc_accuracy`` (share of argmax pi == BC target; the
    pseudo-expert action, or the dataset action when ``bc_target`` is not "pseudo_expert") and
    ``policy_value`` (mean sum_a pi Q). ``loss_bc`` is the weighted term: its cross-entropy, to read against
    ln K, is ``loss_bc / (actor_weight * alpha)``; a ``bc_accuracy`` of 0 beside a moderate ``loss_bc`` early in the
    ramp is a greedy action elsewhere on every state (e.g. a policy that stops). The per-sample squared TD error [*B, 1]
    is also written into the input batch under the ``priority`` key (as TorchRL's Q losses write it).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule, TensorDictSequential
        >>> from torchrl.modules import MLP
        >>> from torchrl.objectives import SoftUpdate, ValueEstimators
        >>> from pebc_torchrl import ActorWeightRamp, PEBCLoss
        >>> _ = torch.manual_seed(0)
        >>> net = TensorDictSequential(  # any module that writes both heads: here two MLPs
        ...     TensorDictModule(MLP(4, 7, num_cells=[32]), ["observation"], ["logits"]),
        ...     TensorDictModule(MLP(4, 7, num_cells=[32]), ["observation"], ["action_value"]))
        >>> loss = PEBCLoss(net, alpha=0.1)
        >>> loss = loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
        >>> updater, ramp = SoftUpdate(loss, tau=1e-4), ActorWeightRamp(loss)
        >>> batch = TensorDict({
        ...     "observation": torch.randn(16, 4),
        ...     "action": torch.randint(7, (16,)),
        ...     "pseudo_expert_action": torch.randint(7, (16,)),
        ...     "next": {"observation": torch.randn(16, 4), "reward": torch.randn(16, 1),
        ...              "done": torch.zeros(16, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(16, 1, dtype=torch.bool)},
        ... }, batch_size=[16])
        >>> out = loss(batch)
        >>> sorted(out.keys())  # doctest: +NORMALIZE_WHITESPACE
        ['actor_weight', 'bc_accuracy', 'entropy', 'loss_actor', 'loss_bc', 'loss_critic',
         'policy_value', 'q_value', 'target_value', 'td_error']
        >>> (out["loss_critic"] + out["loss_actor"] + out["loss_bc"]).backward()
        >>> updater.step(); ramp.step()
        >>> batch["td_error"].shape
        torch.Size([16, 1])
    """

    @dataclass
    class _AcceptedKeys:
        """Batch keys of :class:`PEBCLoss`, renamable with ``loss.set_keys(name=key)``.

        Attributes:
            action: the dataset (behaviour) action index. Defaults to ``"action"``.
            pseudo_expert_action: the pseudo-expert action index a_E(s).
                Defaults to ``"pseudo_expert_action"``.
            reward: the reward, read under ``"next"``. Defaults to ``"reward"``.
            done: episode end (terminated or truncated), read under ``"next"``. Defaults to ``"done"``.
            terminated: true terminal (no bootstrap), read under ``"next"``.
                Defaults to ``"terminated"``.
            logits: the network's policy logits. Defaults to ``"logits"``.
            action_value: the network's Q-values. Defaults to ``"action_value"``.
            priority: where the per-sample squared TD error is written. Defaults to ``"td_error"``.
            priority_weight: importance weights of a prioritized replay buffer, read when
                present. Defaults to ``"priority_weight"``.
        """

        action: NestedKey = "action"
        pseudo_expert_action: NestedKey = "pseudo_expert_action"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        logits: NestedKey = "logits"
        action_value: NestedKey = "action_value"
        priority: NestedKey = "td_error"
        priority_weight: NestedKey = "priority_weight"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    out_keys = [
        "loss_critic",
        "loss_actor",
        "loss_bc",
        "actor_weight",
        "td_error",
        "q_value",
        "target_value",
        "entropy",
        "bc_accuracy",
        "policy_value",
    ]

    network: TensorDictModuleBase
    network_params: TensorDictBase
    target_network_params: TensorDictBase

    def __init__(
        self,
        network: TensorDictModuleBase,
        *,
        alpha: float = 0.1,
        bc_target: str | None = "pseudo_expert",
        actor_objective: str | None = "expected",
        target_value: str = "expected",
        loss_function: str = "l2",
        reduction: str | None = None,
        normalize_rl: bool = False,
        bc_weight: float | None = None,
        cql_weight: float = 0.0,
        check_inputs: str = "first",
    ) -> None:
        if not isinstance(network, TensorDictModuleBase):
            raise TypeError(
                "PEBCLoss: network must be a TensorDictModule (or TensorDictSequential) writing "
                f"'logits' and 'action_value', got {type(network).__name__}."
            )
        reduction = "mean" if reduction is None else reduction
        _check_choice("bc_target", bc_target, _BC_TARGETS)
        _check_choice("actor_objective", actor_objective, _ACTOR_OBJECTIVES)
        _check_choice("target_value", target_value, _TARGET_VALUES)
        _check_choice("loss_function", loss_function, _LOSS_FUNCTIONS)
        _check_choice("reduction", reduction, _REDUCTIONS)
        _check_choice("check_inputs", check_inputs, _CHECK_INPUTS)
        if not (isinstance(alpha, (int, float)) and alpha >= 0):
            raise ValueError(f"PEBCLoss: alpha must be a number >= 0, got {alpha!r}.")
        if bc_weight is not None and not (isinstance(bc_weight, (int, float)) and bc_weight >= 0):
            raise ValueError(f"PEBCLoss: bc_weight must be None or a number >= 0, got {bc_weight!r}.")
        if not (isinstance(cql_weight, (int, float)) and cql_weight >= 0):
            raise ValueError(f"PEBCLoss: cql_weight must be a number >= 0, got {cql_weight!r}.")
        self._in_keys: list | None = None
        super().__init__()
        self.alpha = float(alpha)
        self.bc_target = bc_target
        self.actor_objective = actor_objective
        self.target_value = target_value
        self.loss_function = loss_function
        self.reduction = reduction
        self.check_inputs = check_inputs
        self.normalize_rl = bool(normalize_rl)
        self.cql_weight = float(cql_weight)
        self.bc_weight = None if bc_weight is None else float(bc_weight)
        self._values_checked = False
        self.convert_to_functional(network, "network", create_target_params=True)
        self.register_buffer("actor_weight", torch.ones(()))
        self.register_buffer("actor_weight_step", torch.zeros((), dtype=torch.long))

    # ------------------------------------------------------------------ keys and value estimator
    def set_keys(self, **kwargs) -> None:
        """Renames batch keys (``_AcceptedKeys``).

        The observation is not among them: it is the network's ``in_keys`` (e.g.
        ``TensorDictModule(net, in_keys=["obs"], ...)``).
        """
        known = [f.name for f in dataclasses.fields(self._AcceptedKeys)]
        unknown = [k for k in kwargs if k not in known]
        if unknown:
            hint = (
                "; the observation is the network's in_keys: rename it there"
                if any(k in ("observation", "obs", "pixels") for k in unknown)
                else ""
            )
            raise ValueError(
                f"PEBCLoss.set_keys: unknown key name(s) {', '.join(unknown)}; the names are {', '.join(known)}{hint}"
            ) from None
        super().set_keys(**kwargs)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(
                reward=self.tensor_keys.reward,
                done=self.tensor_keys.done,
                terminated=self.tensor_keys.terminated,
            )
        self._set_in_keys()

    def _set_in_keys(self) -> None:
        keys = self.tensor_keys
        in_keys = {
            unravel_key(keys.action),
            unravel_key(("next", keys.reward)),
            unravel_key(("next", keys.done)),
            unravel_key(("next", keys.terminated)),
            *self.network.in_keys,
            *[unravel_key(("next", key)) for key in self.network.in_keys],
        }
        if self.bc_target == "pseudo_expert":
            in_keys.add(unravel_key(keys.pseudo_expert_action))
        self._in_keys = sorted(in_keys, key=str)

    @property
    def in_keys(self):
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values):
        self._in_keys = values

    def _default_value_estimator(self) -> None:
        # TorchRL builds the estimator on first use when make_value_estimator was not called: say so once, since
        # TorchRL's losses default to gamma 0.99 and a silent 0.9 would surprise.
        warnings.warn(
            "PEBCLoss: make_value_estimator() was not called; using TD(0) with gamma=0.9 (the paper's; "
            "TorchRL's losses default to 0.99). Call loss.make_value_estimator(ValueEstimators.TD0, "
            "gamma=...) to choose.",
            UserWarning,
            stacklevel=4,
        )
        self.make_value_estimator()

    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0, ValueEstimators.TD1, ValueEstimators.TDLambda)

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Builds the critic's target estimator; ``gamma`` defaults to 0.9 (the paper's).

        ``ValueEstimators.TD0`` (the default and the paper's): y = r + gamma (1 - d) V'(s'). ``TD1`` and
        ``TDLambda`` (``lmbda``, TorchRL's default 0.95) read batches of trajectory slices [B, T] (time last, e.g. a
        ``SliceSampler``'s batch reshaped) and return the discounted or lambda-return along each slice,
        bootstrapped with the same V'(s') (the target policy's expectation over the vocabulary, computed by the
        loss and handed to the estimator as ``next_value``) at every step, the slice's last included; it is the
        behaviour's return, not corrected off-policy. GAE and V-trace raise ``NotImplementedError``: both estimate
        the advantage of a state-value critic V(s) on the behaviour's trajectories (V-trace with the behaviour's
        log-probabilities, which a dataset of logs does not hold), and PEBC's critic is Q(s, a).
        """
        if isinstance(value_type, ValueEstimatorBase):
            self._value_estimator = value_type
            self.value_type = type(value_type)
            self._forward_value_estimator_keys()
            return self
        value_type = self.default_value_estimator if value_type is None else value_type
        if value_type in (ValueEstimators.GAE, ValueEstimators.VTrace, "gae", "GAE", "vtrace", "VTrace"):
            raise NotImplementedError(
                f"PEBCLoss does not support {getattr(value_type, 'name', value_type)}: it estimates the advantage "
                "of a state-value critic V(s) on the behaviour's own trajectories (V-trace also needs the "
                "behaviour's log-probabilities), and PEBC's critic is Q(s, a); use TD0, TD1 or TDLambda."
            )
        hyperparams.setdefault("gamma", DEFAULT_GAMMA)
        if self._default_device is not None:
            hyperparams.setdefault("device", self._default_device)
        if value_type in (ValueEstimators.TDLambda, "td_lambda", "TDLambda"):
            # torchrl 0.15's vectorised lambda-return fails (IndexError) for lmbda below ~1e-8 and loses precision
            # below 1e-3 (2.5e-4 at 1e-4): the loop version there
            hyperparams.setdefault("vectorized", hyperparams.get("lmbda", 0.95) >= 1e-3)
        dispatch_value_estimator(
            self, value_type, supported=self.SUPPORTED_VALUE_ESTIMATORS, value_network=None, **hyperparams
        )
        self._forward_value_estimator_keys()
        return self

    # ------------------------------------------------------------------ input checks
    def _get(self, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
        return get_key("PEBCLoss", tensordict, key)

    def _run_network(self, tensordict: TensorDictBase, params: TensorDictBase):
        keys = self.tensor_keys
        for key in self.network.in_keys:
            self._get(tensordict, key)
        td = tensordict.select(*self.network.in_keys)
        with params.to_module(self.network):
            td = self.network(td)
        for key in (keys.logits, keys.action_value):
            if key not in td.keys(True):
                raise KeyError(f"PEBCLoss: the network did not write {key!r}; it writes {self.network.out_keys}.")
        logits, action_value = td.get(keys.logits), td.get(keys.action_value)
        if logits.shape != action_value.shape or logits.ndim == 0:
            raise ValueError(
                f"PEBCLoss: {keys.logits!r} and {keys.action_value!r} must have the same shape "
                f"[*B, K], got {tuple(logits.shape)} and {tuple(action_value.shape)}."
            )
        return logits, action_value

    def _should_check_values(self) -> bool:
        # Value checks need the values on the host: a synchronisation, and a graph break under
        # torch.compile. Keys, shapes and dtypes are checked on every batch (they cost nothing).
        if is_compiling() or self.check_inputs == "never":
            return False
        return self.check_inputs == "always" or not self._values_checked

    def _online(self, tensordict: TensorDictBase) -> _Online:
        """The online network's outputs and the batch's checked action indices."""
        keys = self.tensor_keys
        logits, action_value = self._run_network(tensordict, self.network_params)
        batch_shape, num_actions = logits.shape[:-1], logits.shape[-1]
        reward = (
            check_transitions(
                "PEBCLoss",
                tensordict,
                {"reward": keys.reward, "done": keys.done, "terminated": keys.terminated},
                shape=(*batch_shape, 1),
            )
            if self._needs_rl_keys(tensordict)
            else None
        )
        if reward is None:  # BC only, on a batch of demonstrations: no reward, no next state
            reward = torch.zeros((*batch_shape, 1), device=logits.device)
        check = self._should_check_values()
        indices = {keys.action: action_index("PEBCLoss", tensordict, keys.action, batch_shape, num_actions, check)}
        if self.bc_target == "pseudo_expert":
            indices[keys.pseudo_expert_action] = action_index(
                "PEBCLoss", tensordict, keys.pseudo_expert_action, batch_shape, num_actions, check
            )
        if check:
            check_ranges("PEBCLoss", num_actions, indices, reward)
            self._values_checked = True
        action = indices[keys.action]
        return _Online(
            logits, action_value, logits.log_softmax(-1), action, indices.get(keys.pseudo_expert_action, action)
        )

    def _needs_rl_keys(self, tensordict: TensorDictBase) -> bool:
        """Whether the critic runs: always, unless the loss is BC only (``actor_objective=None``).

        BC only trains no critic, on demonstrations with or without rewards.
        """
        return self.actor_objective is not None

    def _reduce_term(self, loss: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        # TorchRL's reduction: priority weights (sum w l / sum w) and loss masks, e.g. a padded
        # SliceSampler's ("collector", "mask"), apply to every term alike.
        return self._reduce_loss(loss, tensordict, weights=self._maybe_get_priority_weight(tensordict))

    # ------------------------------------------------------------------ the terms
    def critic_loss(self, tensordict: TensorDictBase, online: _Online | None = None):
        """Returns ``(loss_critic, metadata)``, the TD loss against the target network.

        The loss is (Q(s, a) - y)^2 (+ the CQL penalty when ``cql_weight > 0``).

        Writes the per-sample squared TD error [*B, 1] into ``tensordict`` under the ``priority``
        key, as TorchRL's Q losses do. Metadata: ``td_error``, ``q_value``, ``target_value``.
        """
        online = self._online(tensordict) if online is None else online
        # ---- critic: y = r + gamma (1 - d) V'(s') with the target network
        with torch.no_grad():
            next_logits, next_q = self._run_network(tensordict.get("next"), self.target_network_params)
            if self.target_value == "expected":
                next_value = (next_logits.softmax(-1) * next_q).sum(-1, keepdim=True)
            else:
                next_action = _sample_index(next_logits.log_softmax(-1)).unsqueeze(-1)
                next_value = next_q.gather(-1, next_action)
            if not isinstance(self.value_estimator, TD0Estimator) and tensordict.ndim < 2:
                raise ValueError(
                    f"PEBCLoss: the {type(self.value_estimator).__name__} estimator reads trajectory slices [B, T] "
                    f"(time "
                    f"last); got a batch of shape {tuple(tensordict.batch_size)}: reshape a SliceSampler's "
                    f"batch to [B, T], or use ValueEstimators.TD0 on single transitions"
                )
            target = self.value_estimator.value_estimate(tensordict, next_value=next_value)
        chosen_q = online.action_value.gather(-1, online.action.unsqueeze(-1))
        loss = distance_loss(chosen_q, target, self.loss_function).squeeze(-1)
        if self.cql_weight > 0:  # conservative critic: values of actions outside the data pushed down
            loss = loss + self.cql_weight * (online.action_value.logsumexp(-1) - chosen_q.squeeze(-1))
        with torch.no_grad():
            td_error = (chosen_q - target).pow(2)
            tensordict.set(self.tensor_keys.priority, td_error, inplace=True)
        metadata = {"td_error": td_error.mean(), "q_value": chosen_q.detach().mean(), "target_value": target.mean()}
        return self._reduce_term(loss, tensordict), metadata

    def actor_loss(self, tensordict: TensorDictBase, online: _Online | None = None):
        """``(loss_actor, metadata)``: w_actor * L_rl, the off-policy policy gradient.

        Zero (without gradient) when ``actor_objective=None``. Metadata: ``policy_value``
        (mean sum_a pi Q), ``entropy`` (mean entropy of pi), ``actor_weight``.
        """
        online = self._online(tensordict) if online is None else online
        log_pi = online.log_pi
        with torch.no_grad():
            pi = log_pi.exp()
            q = online.action_value.detach()
            policy_value = (pi * q).sum(-1, keepdim=True)
            advantage = q - policy_value
        if self.actor_objective == "expected":
            loss = -(pi * advantage * log_pi).sum(-1)
        elif self.actor_objective == "sampled":
            policy_action = _sample_index(log_pi.detach()).unsqueeze(-1)
            loss = -(advantage.gather(-1, policy_action) * log_pi.gather(-1, policy_action)).squeeze(-1)
        else:
            loss = torch.zeros(log_pi.shape[:-1], device=log_pi.device)
        if self.normalize_rl:  # the scale weighs the samples as every term does (masks, priority weights)
            scale = self._reduce_loss(
                policy_value.abs().squeeze(-1),
                tensordict,
                reduction="mean",
                weights=self._maybe_get_priority_weight(tensordict),
            )
            loss = loss / scale.clamp_min(1e-6)
        with torch.no_grad():
            entropy = -(pi * log_pi).sum(-1)
        metadata = {
            "policy_value": policy_value.mean(),
            "entropy": entropy.mean(),
            "actor_weight": self.actor_weight.detach().clone(),
        }
        return self.actor_weight * self._reduce_term(loss, tensordict), metadata

    def bc_loss(self, tensordict: TensorDictBase, online: _Online | None = None):
        """Returns ``(loss_bc, metadata)``, the cross-entropy toward the BC target.

        The loss is w_actor * alpha * L_bc (``bc_weight * L_bc`` when given).

        Zero (without gradient) when ``bc_target=None``. Metadata: ``bc_accuracy``.
        """
        online = self._online(tensordict) if online is None else online
        if self.bc_target is None:
            loss = torch.zeros(online.log_pi.shape[:-1], device=online.log_pi.device)
        else:
            loss = -online.log_pi.gather(-1, online.bc_action.unsqueeze(-1)).squeeze(-1)
        with torch.no_grad():
            bc_accuracy = (online.logits.argmax(-1) == online.bc_action).float().mean()
        weight = self.actor_weight * self.alpha if self.bc_weight is None else self.bc_weight
        return weight * self._reduce_term(loss, tensordict), {"bc_accuracy": bc_accuracy}

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Computes the PEBC losses and diagnostics for a batch of transitions.

        The three terms of :meth:`critic_loss`, :meth:`actor_loss` and :meth:`bc_loss`, sharing
        one forward pass of the online network. As TorchRL's losses, it also takes the batch's tensors as keyword
        arguments named after :attr:`in_keys` (a nested key joined by ``_``: ``next_reward``; ``set_keys`` renames
        follow) and then returns the entries of :attr:`out_keys` as a tuple, in that order:
        ``loss_critic, loss_actor, loss_bc, *diagnostics = loss(observation=..., action=..., ...)``.
        """
        online = self._online(tensordict)
        out = {}
        metadata: dict[str, torch.Tensor] = {}
        terms = (("loss_critic", self.critic_loss), ("loss_actor", self.actor_loss), ("loss_bc", self.bc_loss))
        for name, term in terms:
            if name == "loss_critic" and not self._needs_rl_keys(tensordict):
                nan = torch.full((), float("nan"), device=online.logits.device)
                out[name] = torch.zeros((), device=online.logits.device)
                metadata.update(td_error=nan, q_value=nan, target_value=nan)
                continue
            out[name], meta = term(tensordict, online)
            metadata.update(meta)
        out.update(metadata)
        return TensorDict(out, batch_size=[])
