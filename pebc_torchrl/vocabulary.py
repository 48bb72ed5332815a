"""The action vocabulary: K trajectory prototypes from k-means over expert futures.

A prototype is a trajectory of T waypoints in the ego frame (x forward, y left, metres), 0.5 s
apart. Prototype 0 is the all-zero "stop" trajectory when the vocabulary is fitted with
``stop_prototype=True`` (the paper's vocabulary always lets the planner stop).

k-means (Lloyd) runs in torch: greedy k-means++ seeding (``2 + ln K`` candidates per centre, the
choice of scikit-learn and of Arthur & Vassilvitskii), Lloyd iterations until the centres move less
than ``tol`` times the data variance, empty clusters re-seeded with the points farthest from their
centres. Distances are computed in row chunks so that N = 1M, K = 4096, T = 6 stays far below 4 GB.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from typing import Any

import torch

from pebc_torchrl.progress import progress_bar
from pebc_torchrl.threads import fixed_threads

__all__ = ["ActionVocabulary", "FIT_THREADS"]

#: torch threads of every k-means fit, whatever the caller's (see ``ActionVocabulary.fit``)
FIT_THREADS = 2

FORMAT_NAME = "pebc_torchrl.ActionVocabulary"
FORMAT_VERSION = 1
# distance-matrix entries per chunk: on a CPU a block that stays in cache (1 MB in float32) while its row minimum
# is taken (1.6x faster per Lloyd step than 64 MB blocks at K = 256, the same result); on a GPU large blocks
# (64 MB) keep the kernel launches few
_CHUNK_ELEMENTS = {"cpu": 1 << 18}
_CHUNK_ELEMENTS_DEFAULT = 1 << 24


def _check_trajectories(trajectories: torch.Tensor, name: str, horizon: int | None = None) -> None:
    if not isinstance(trajectories, torch.Tensor) or not trajectories.is_floating_point():
        raise ValueError(
            f"{name} must be a float tensor of shape [..., T, 2], got "
            f"{type(trajectories).__name__} {getattr(trajectories, 'dtype', '')}."
        )
    if trajectories.ndim < 2 or trajectories.shape[-1] != 2:
        raise ValueError(f"{name} must have shape [..., T, 2] (x, y waypoints); got {tuple(trajectories.shape)}.")
    if horizon is not None and trajectories.shape[-2] != horizon:
        raise ValueError(f"{name} has T={trajectories.shape[-2]} waypoints; the vocabulary has T={horizon}.")
    if not torch.isfinite(trajectories).all():
        raise ValueError(f"{name} holds NaN or infinite values.")


def _chunk_rows(num_rows: int, num_cols: int, device: torch.device) -> int:
    elements = _CHUNK_ELEMENTS.get(device.type, _CHUNK_ELEMENTS_DEFAULT)
    return max(1, min(num_rows, elements // max(1, num_cols)))


def _nearest_sqdist(points: torch.Tensor, centres: torch.Tensor, centre_sqnorm: torch.Tensor):
    """(argmin index, min squared distance) of each row of ``points`` over ``centres``, chunked.

    ``||x - c||^2 = ||x||^2 - 2 x.c + ||c||^2`` in the dtype of the inputs; float64 makes the argmin
    exact for all practical purposes.
    """
    index = torch.empty(points.shape[0], dtype=torch.long, device=points.device)
    sqdist = torch.empty(points.shape[0], dtype=points.dtype, device=points.device)
    step = _chunk_rows(points.shape[0], centres.shape[0], points.device)
    for start in range(0, points.shape[0], step):
        chunk = points[start : start + step]
        # ||c||^2 - 2 x.c, then + ||x||^2 after the min (it does not change the argmin)
        partial = torch.addmm(centre_sqnorm.unsqueeze(0), chunk, centres.T, alpha=-2.0)
        best, arg = partial.min(-1)
        index[start : start + step] = arg
        sqdist[start : start + step] = (best + chunk.pow(2).sum(-1)).clamp_min_(0.0)
    return index, sqdist


class ActionVocabulary:
    """K trajectory prototypes [K, T, 2] (ego frame, metres, ``dt`` seconds apart).

    Args:
        prototypes (Tensor): float [K, T, 2].

    Keyword Args:
        dt (float): seconds between waypoints. Defaults to 0.5.
        metadata (dict, optional): provenance (seed, fit quality, ...), kept by :meth:`save`.

    Examples:
        >>> import torch
        >>> gen = torch.Generator().manual_seed(0)
        >>> futures = torch.randn(500, 6, 2, generator=gen).cumsum(1)   # N trajectories [N, T, 2]
        >>> vocab = ActionVocabulary.fit(futures, num_actions=16, seed=0)
        >>> len(vocab), vocab.horizon, vocab.prototypes.shape
        (16, 6, torch.Size([16, 6, 2]))
        >>> bool(vocab.prototypes[0].abs().sum() == 0)   # the stop prototype
        True
        >>> vocab.nearest(futures[:3]).shape
        torch.Size([3])
        >>> idx = vocab.nearest(futures)
        >>> d = vocab.distance(idx, torch.zeros_like(idx))   # mean squared waypoint distance to "stop"
        >>> d.shape, bool((d >= 0).all())
        (torch.Size([500]), True)
    """

    def __init__(self, prototypes: torch.Tensor, *, dt: float = 0.5, metadata: dict[str, Any] | None = None) -> None:
        _check_trajectories(prototypes, "prototypes")
        if prototypes.ndim != 3:
            raise ValueError(f"prototypes must have shape [K, T, 2], got {tuple(prototypes.shape)}.")
        if not (dt > 0):
            raise ValueError(f"dt must be > 0 seconds, got {dt}.")
        self.prototypes = prototypes.detach().to(torch.float32).contiguous()
        self.dt = float(dt)
        self.metadata = dict(metadata or {})
        self._cache: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}

    @classmethod
    def discrete(cls, num_actions: int) -> ActionVocabulary:
        """``num_actions`` actions without trajectories (T = 0): the action set of a plain discrete task (a dataset
        of your own, :meth:`~pebc_torchrl.data.OfflineDataset.from_replay_buffer`). What needs trajectories (the
        pseudo-expert, :meth:`nearest`, the trajectory-embedding networks) refuses it in one line.

        Examples:
            >>> vocab = ActionVocabulary.discrete(3)
            >>> len(vocab), vocab.horizon, vocab.has_trajectories
            (3, 0, False)
        """
        if isinstance(num_actions, bool) or not isinstance(num_actions, int) or num_actions < 1:
            raise ValueError(f"num_actions must be an int >= 1, got {num_actions!r}.")
        return cls(torch.zeros(num_actions, 0, 2), metadata={"kind": "discrete"})

    @property
    def has_trajectories(self) -> bool:
        """Whether the actions are trajectories (T > 0), not only indices (:meth:`discrete`)."""
        return self.horizon > 0

    def _require_trajectories(self, use: str) -> None:
        if not self.has_trajectories:
            raise ValueError(
                f"{use} needs a trajectory vocabulary; this one has K={len(self)} actions without "
                f"trajectories (ActionVocabulary.discrete)."
            )

    # ------------------------------------------------------------------ basic properties
    def __len__(self) -> int:
        return self.prototypes.shape[0]

    @property
    def num_actions(self) -> int:
        """K."""
        return len(self)

    @property
    def horizon(self) -> int:
        """T, the waypoints per prototype."""
        return self.prototypes.shape[1]

    def to(self, device: torch.device | str) -> ActionVocabulary:
        """A copy on ``device``."""
        return ActionVocabulary(self.prototypes.to(device), dt=self.dt, metadata=self.metadata)

    def __repr__(self) -> str:
        return f"ActionVocabulary(K={len(self)}, T={self.horizon}, dt={self.dt})"

    # ------------------------------------------------------------------ lookups
    def _flat_prototypes(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        key = (str(device),)
        if key not in self._cache:
            flat = self.prototypes.to(device=device, dtype=torch.float64).flatten(1)
            self._cache[key] = (flat, flat.pow(2).sum(-1))
        return self._cache[key]

    def nearest(self, trajectories: torch.Tensor) -> torch.Tensor:
        """Index of the nearest prototype (Euclidean over all waypoints), int64 of shape ``[*B]``.

        ``trajectories`` is float [*B, T, 2]. The argmin is exact: distances are computed in
        float64, in chunks.
        """
        self._require_trajectories("ActionVocabulary.nearest")
        _check_trajectories(trajectories, "trajectories", self.horizon)
        batch_shape = trajectories.shape[:-2]
        flat = trajectories.reshape(-1, self.horizon * 2).to(torch.float64)
        centres, centre_sqnorm = self._flat_prototypes(flat.device)
        index, _ = _nearest_sqdist(flat, centres, centre_sqnorm)
        return index.reshape(batch_shape)

    def distance(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Mean over waypoints of the squared distance between ``prototypes[a]`` and ``prototypes[b]`` (m^2)."""
        self._require_trajectories("ActionVocabulary.distance")
        for name, index in (("a", a), ("b", b)):
            if index.dtype != torch.long:
                raise ValueError(f"distance: {name} must be int64 action indices, got {index.dtype}.")
            if index.numel() and (index.min() < 0 or index.max() >= len(self)):
                raise ValueError(
                    f"distance: {name} must lie in [0, {len(self)}), found [{int(index.min())}, {int(index.max())}]."
                )
        prototypes = self.prototypes.to(a.device)
        return (prototypes[a] - prototypes[b]).pow(2).sum(-1).mean(-1)

    def fit_quality(self, trajectories: torch.Tensor) -> dict[str, float]:
        """Inertia (sum of squared distances to the nearest prototype) and mean displacement (m per waypoint)."""
        _check_trajectories(trajectories, "trajectories", self.horizon)
        flat = trajectories.reshape(-1, self.horizon * 2).to(torch.float64)
        centres, centre_sqnorm = self._flat_prototypes(flat.device)
        index, sqdist = _nearest_sqdist(flat, centres, centre_sqnorm)
        displacement = (
            (trajectories.reshape(-1, self.horizon, 2).to(torch.float64) - centres[index].reshape(-1, self.horizon, 2))
            .norm(dim=-1)
            .mean()
        )
        return {"inertia": float(sqdist.sum()), "mean_displacement_m": float(displacement)}

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(
        cls,
        trajectories: torch.Tensor,
        num_actions: int,
        *,
        iters: int = 100,
        seed: int = 0,
        stop_prototype: bool = True,
        device: torch.device | str | None = None,
        tol: float = 1e-4,
        dt: float = 0.5,
        progress: bool = False,
    ) -> ActionVocabulary:
        """k-means over ``trajectories`` [N, T, 2]; the same for a seed whatever the caller's torch threads (it runs
        on ``FIT_THREADS`` of them).

        Args:
            trajectories: expert futures in the ego frame, float [N, T, 2].
            num_actions: K, including the stop prototype when ``stop_prototype``.

        Keyword Args:
            iters: maximum Lloyd iterations. Defaults to 100.
            seed: seed of the k-means++ seeding. Defaults to 0.
            stop_prototype: fix prototype 0 at the all-zero trajectory. Defaults to True.
            device: where to compute (defaults to the data's device).
            tol: stop when the squared centre shift is below ``tol`` times the mean data variance
                (scikit-learn's criterion). Defaults to 1e-4.
            dt: seconds between waypoints. Defaults to 0.5.
            progress: show a progress bar.
        """
        _check_trajectories(trajectories, "trajectories")
        if trajectories.ndim != 3:
            raise ValueError(f"trajectories must have shape [N, T, 2], got {tuple(trajectories.shape)}.")
        num_points, horizon, _ = trajectories.shape
        if not (isinstance(num_actions, int) and num_actions >= 1):
            raise ValueError(f"num_actions must be a positive int, got {num_actions!r}.")
        if num_actions > num_points + int(stop_prototype):
            raise ValueError(f"num_actions K={num_actions} is larger than the number of trajectories N={num_points}.")
        device = torch.device(device) if device is not None else trajectories.device
        points = trajectories.reshape(num_points, -1).to(device=device, dtype=torch.float32)
        generator = torch.Generator(device=device).manual_seed(seed)
        num_fixed = 1 if stop_prototype else 0

        # a fixed thread count: float32 sums split by thread land in another local optimum with another count (two
        # threads against one: toy v2's K = 256 prototypes up to 26 m apart), and a vocabulary must not depend on the
        # machine; two, the count the committed studies' vocabularies were fitted with
        with fixed_threads(FIT_THREADS):
            centres = _kmeans_plus_plus(points, num_actions, num_fixed, generator, progress)
            threshold = tol * float(points.var(0).mean())
            iterations = range(iters)
            if progress:
                iterations = progress_bar(iterable=iterations, desc=f"k-means K={num_actions}", leave=False)
            num_iters = 0
            for num_iters in iterations:  # noqa: B007 (the count of iterations run is read after the loop)
                assignment, sqdist = _nearest_sqdist(points, centres, centres.pow(2).sum(-1))
                new_centres = _update_centres(points, assignment, sqdist, centres, num_fixed)
                shift = float((new_centres - centres).pow(2).sum())
                centres = new_centres
                if shift <= threshold:
                    break
        vocab = cls(centres.reshape(num_actions, horizon, 2).cpu(), dt=dt)
        vocab.metadata = {
            "num_actions": num_actions,
            "horizon": horizon,
            "dt": dt,
            "seed": seed,
            "stop_prototype": stop_prototype,
            "num_trajectories": num_points,
            "lloyd_iterations": num_iters + 1,
            **vocab.fit_quality(trajectories.to(device)),
        }
        return vocab

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> None:
        """Writes prototypes and metadata to ``path`` atomically (temporary file, then rename)."""
        path = os.fspath(path)
        payload = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "prototypes": self.prototypes.cpu(),
            "dt": self.dt,
            "metadata_json": json.dumps(self.metadata, sort_keys=True),
        }
        directory = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(prefix=".vocabulary-", suffix=".tmp", dir=directory)
        try:
            with os.fdopen(fd, "wb") as f:
                torch.save(payload, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.remove(tmp)
            raise

    @classmethod
    def load(cls, path: str | os.PathLike) -> ActionVocabulary:
        """Reads a vocabulary written by :meth:`save`; never unpickles arbitrary objects."""
        path = os.fspath(path)
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise
        except Exception as err:
            raise ValueError(f"{path}: not a readable vocabulary file ({type(err).__name__}: {err}).") from err
        if not isinstance(payload, dict) or payload.get("format") != FORMAT_NAME:
            raise ValueError(f"{path}: not a {FORMAT_NAME} file.")
        version = payload.get("format_version")
        if not isinstance(version, int) or version > FORMAT_VERSION:
            raise ValueError(f"{path}: format version {version!r} is newer than this library's ({FORMAT_VERSION}).")
        return cls(payload["prototypes"], dt=float(payload["dt"]), metadata=json.loads(payload["metadata_json"]))


def _kmeans_plus_plus(
    points: torch.Tensor, num_centres: int, num_fixed: int, generator: torch.Generator, progress: bool
) -> torch.Tensor:
    """Greedy k-means++: each new centre is the best of ``2 + ln K`` D^2-sampled candidates."""
    num_points, dim = points.shape
    centres = torch.zeros(num_centres, dim, dtype=points.dtype, device=points.device)
    point_sqnorm = points.pow(2).sum(-1)
    if num_fixed:
        closest = point_sqnorm.clone()  # squared distance to the fixed zero centre
        start = 1
    else:
        first = torch.randint(num_points, (1,), generator=generator, device=points.device)
        centres[0] = points[first]
        closest = (points - centres[0]).pow(2).sum(-1)
        start = 1
    num_trials = 2 + int(math.log(num_centres))
    steps = range(start, num_centres)
    if progress:
        steps = progress_bar(iterable=steps, desc="k-means++", leave=False)
    for k in steps:
        potential = closest.sum()
        if potential <= 0:  # every point already sits on a centre: duplicate the first point
            centres[k] = points[0]
            continue
        candidates = torch.multinomial(closest, num_trials, replacement=True, generator=generator)
        cand = points[candidates]  # [L, D]
        # squared distance of every point to each candidate: [L, N]
        cand_sqdist = (
            point_sqnorm.unsqueeze(0) - 2.0 * cand @ points.T + cand.pow(2).sum(-1, keepdim=True)
        ).clamp_min_(0.0)
        new_closest = torch.minimum(closest.unsqueeze(0), cand_sqdist)
        best = int(new_closest.sum(-1).argmin())
        centres[k] = cand[best]
        closest = new_closest[best]
    return centres


def _update_centres(
    points: torch.Tensor, assignment: torch.Tensor, sqdist: torch.Tensor, centres: torch.Tensor, num_fixed: int
) -> torch.Tensor:
    """Lloyd's mean step; empty clusters take the points farthest from their centres."""
    num_centres = centres.shape[0]
    sums = torch.zeros_like(centres).index_add_(0, assignment, points)
    counts = torch.bincount(assignment, minlength=num_centres).to(points.dtype)
    new_centres = sums / counts.clamp_min(1.0).unsqueeze(-1)
    empty = counts == 0
    empty[:num_fixed] = False
    num_empty = int(empty.sum())
    if num_empty:
        farthest = sqdist.topk(num_empty).indices
        new_centres[empty] = points[farthest]
    new_centres[:num_fixed] = centres[:num_fixed]
    return new_centres
