"""The datasets a study trains on: behaviour mixtures collected once per size (data seed 0), relabelled copies.

Each dataset lives under ``<cache>/data/<content key>`` of what determines it (the mixture, the sizes, the world
and its version, the package version), so two studies of the same size share it and a later session rebuilds the
same one. The main table's data groups are the appendix's mixtures M2 (``*``: VAD sigma 0.2 + 0.4) and M3
(``†``: VAD sigma 0.2 + random).

Examples:
    >>> DATA["*"]
    'vad:0.2=1,vad:0.4=1'
"""

from __future__ import annotations

import os
import shutil
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from pathlib import Path

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.data.build import DatasetConfig, build_dataset
from pebc_torchrl.data.collect import parse_mixture
from pebc_torchrl.envs.world import DEFAULT_WORLD
from pebc_torchrl.progress import progress_bar
from pebc_torchrl.study.paper import PAPER_MIXTURES
from pebc_torchrl.study.store import RESULTS_VERSION, content_key

__all__ = ["DATA", "PAPER_REWARD", "dataset", "datasets", "m2_dataset", "relabelled"]

#: data group of the main table -> behaviour mixture (the appendix's M2 and M3)
DATA = {"*": PAPER_MIXTURES["M2"][1], "†": PAPER_MIXTURES["M3"][1]}
#: (w_imitation, C_event) that ``build_dataset`` labels with: the paper's
PAPER_REWARD = (0.1, -10.0)


def dataset(mixture: str, size: dict, cache: Path, only_cached: bool = False, verbose: bool = True) -> Path:
    """The dataset of a behaviour mixture at this study size (``scenes``, ``sweeps``, ``il_steps``, ``testbed`` and,
    where given, ``world`` and ``observation``), collected once (data seed 0) under ``cache``."""
    spec = {
        "mixture": mixture,
        "scenes": size["scenes"],
        "sweeps": size["sweeps"],
        "il_steps": size["il_steps"],
        "testbed": size["testbed"],
        "version": RESULTS_VERSION,
        **({"world": size["world"]} if "world" in size else {}),
        **({"observation": size["observation"]} if "observation" in size else {}),
    }
    path = Path(cache) / "data" / content_key(spec)
    if not (path / "metadata.json").exists():
        if only_cached:
            raise FileNotFoundError(
                f"{path}: the {mixture} dataset of this study size is not in the cache; "
                "run benchmarks/closed_loop.py first."
            )
        build_dataset(
            DatasetConfig(
                mixture=spec["mixture"],
                sweeps=spec["sweeps"],
                scenes=spec["scenes"],
                il_steps=spec["il_steps"],
                out=str(path),
                cache=str(Path(cache) / "il"),
                testbed=spec["testbed"],
                world=size.get("world", DEFAULT_WORLD),
                observation=size.get("observation", "vector"),
            ),
            verbose=verbose,
        )
    return path


def datasets(
    mixtures: set[str], size: dict, cache: Path, executor: Executor | None, only_cached: bool = False
) -> dict[str, Path]:
    """The datasets of ``mixtures``, on the local worker processes when there are some: first one that trains (and
    caches) the VAD base and one that trains the VADv2 base, side by side, then the rest (they load the bases)."""
    kinds = {m: {entry.kind for entry in parse_mixture(m)} for m in mixtures}
    firsts = [
        first
        for first in (
            next((m for m in sorted(mixtures) if kinds[m] & {"vad", "vadv2"} == {base}), None)
            for base in ("vad", "vadv2")
        )
        if first is not None
    ]
    paths = {}
    for batch in (firsts, sorted(mixtures - set(firsts))):
        if isinstance(executor, ProcessPoolExecutor) and not only_cached:
            futures = {m: executor.submit(dataset, m, size, cache, verbose=False) for m in batch}
            with progress_bar(total=len(futures), desc="datasets", disable=not futures, log_interval=0) as progress:
                for future in as_completed(futures.values()):
                    future.result()
                    progress.update()
            paths.update({m: future.result() for m, future in futures.items()})
        else:
            paths.update({m: dataset(m, size, cache, only_cached) for m in batch})
    return paths


def relabelled(source: Path, w_imitation: float, c_event: float, cache: Path, **labelling) -> Path:
    """A copy of ``source`` with its rewards relabelled (no new rollouts); the source is untouched.

    ``labelling``: further arguments of ``OfflineDataset.label`` (``d_max``, ``huber_delta``, ``forward_only``, or
    ``c_collision`` for a collision cost of its own).
    """
    if (w_imitation, c_event) == PAPER_REWARD and not labelling:
        return source
    key = {"w": w_imitation, "c": c_event, **labelling} if labelling else {"w": w_imitation, "c": c_event}
    path = Path(cache) / "data" / f"{Path(source).name}__relabel_{content_key(key)}"
    if not (path / "metadata.json").exists():
        work = path.with_name(path.name + ".work")
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(source, work)
        weights = {"w_imitation": w_imitation, "c_collision": c_event, "c_off_road": c_event, "c_off_route": c_event}
        OfflineDataset.load(work, with_labels=False).label(**{**weights, **labelling})
        work.replace(path)
    return path


def m2_dataset(work, *, scenes: int, il_steps: int) -> str:
    """A small labelled VAD(0.2) + VAD(0.4) 1:1 dataset (the study's * mixture, 2 sweeps) under ``work``; its path
    (the throughput benchmarks' data)."""
    out = os.path.join(str(work), "dataset")
    build_dataset(
        DatasetConfig(
            mixture=DATA["*"], sweeps=2, scenes=scenes, il_steps=il_steps, out=out, cache=os.path.join(str(work), "il")
        ),
        verbose=False,
    )
    return out
