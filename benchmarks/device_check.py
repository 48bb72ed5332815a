"""A prepared device check: what a GPU does with this package, in one script of <= 8 minutes on one GPU.

    python benchmarks/device_check.py                 # on the machine with the GPU (cuda when there is one)
    python benchmarks/device_check.py --smoke         # CPU, tiny sizes, seconds (the default tests run it)

Rows (each timed on ``--device``, the JSON names the device):

1. ``loss``: updates per second of PEBC and both DiscreteCQLs (target fixed / stock) on the action-query
   network at K = 256 and 4096, eager and ``torch.compile``'d (``benchmarks/loss_throughput.py``'s
   side-by-side timing);
2. ``training``: updates per second of ``train()`` (PEBC, the toy preset) with the dataset memory-mapped on the
   host against the dataset on the device (``--storage-device``), and with ``--compile``;
3. ``paper_network``: the paper preset's network (ActionQueryActorCritic, K = 4096) at the paper's batch 8 and
   at 256, PEBC updates per second (synthetic batches);
4. ``environment``: decisions per second of the toy environment at batch 256 and 4096;
5. ``seed_batching``: five seeds at batch 8 and 128 trained as one batched computation against five runs one after
   another, eager and compiled (on CUDA ``mode="reduce-overhead"``: the batched update under CUDA graphs).
"""

from __future__ import annotations

import contextlib
import io
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from pebc_torchrl.cli import parse
from pebc_torchrl.envs import OBSERVATION_DIM, ToyDrivingEnv, build_suite, default_vocabulary
from pebc_torchrl.study.data import m2_dataset
from pebc_torchrl.study.provenance import command, machine, pin_kernels, write_json
from pebc_torchrl.training import resolve_config, train, train_seeds


@dataclass
class Config:
    device: str = "cuda" if torch.cuda.is_available() else "cpu"
    """the device checked"""
    smoke: bool = False
    """CPU, tiny sizes, no compilation: seconds"""
    out: str = "benchmarks/results/device_check.json"
    """JSON output"""


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def loss_rows(device: str, smoke: bool) -> list[dict]:
    from pebc_torchrl.study import loss_timing as loss_throughput

    cfg = loss_throughput.Config(
        num_actions=[16] if smoke else [256, 4096],
        batch_size=32 if smoke else 256,
        rounds=1 if smoke else 3,
        iters=2 if smoke else 10,
        devices=[device],
    )
    rows = []
    for compiled in (False,) if smoke else (False, True):
        for k in cfg.num_actions:
            times, errors, _ = loss_throughput.time_side_by_side(
                ["pebc", "dcql_fixed", "dcql_stock"], cfg, k, cfg.batch_size, device, compiled
            )
            rows += [
                {
                    "section": "loss",
                    "loss": name,
                    "num_actions": k,
                    "compiled": compiled,
                    "batch_size": cfg.batch_size,
                    "updates_per_s": 1 / seconds,
                }
                for name, seconds in times.items()
            ]
            rows += [
                {"section": "loss", "loss": name, "num_actions": k, "compiled": compiled, "error": err}
                for name, err in errors.items()
            ]
    return rows


def _train_rate(device: str, work: Path, name: str, **overrides) -> float:
    cfg = resolve_config(
        "smoke" if overrides.pop("smoke") else "toy",
        algo="pebc",
        device=device,
        eval_every=0,
        final_eval=False,
        out=str(work / "runs"),
        run_name=name,
        **overrides,
    )
    start = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        train(cfg, progress=False)
    _sync(device)
    return cfg.run.steps / (time.perf_counter() - start)


def training_rows(device: str, smoke: bool, dataset: str, work: Path) -> list[dict]:
    steps = 10 if smoke else 500
    variants = [("memmap on the host", {}), (f"on {device}", {"storage_device": device})]
    if not smoke:
        variants.append((f"on {device}, compiled", {"storage_device": device, "compile": True}))
    return [
        {
            "section": "training",
            "storage": label,
            "steps": steps,
            "updates_per_s": _train_rate(
                device, work, f"train_{i}", smoke=smoke, dataset=dataset, steps=steps, checkpoint_every=steps, **extra
            ),
        }
        for i, (label, extra) in enumerate(variants)
    ]


def pixel_rows(device: str, smoke: bool, work: Path) -> list[dict]:
    """The pixel network (``pixel_mlp_prototype``, stack 2) trained from the raster, the frames on the device, at
    batch 8 and 128: where a GPU's convolutions pay (a small random-action dataset: the cost is the network's)."""
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    path = work / "pixels"
    build_dataset(
        DatasetConfig(
            mixture="random=1",
            sweeps=1,
            scenes=2 if smoke else 64,
            observation="pixels",
            num_actions=16 if smoke else 256,
            out=str(path),
            cache=str(work / "il"),
        ),
        verbose=False,
    )
    steps = 4 if smoke else 300
    return [
        {
            "section": "pixels",
            "batch_size": batch,
            "steps": steps,
            "updates_per_s": _train_rate(
                device,
                work,
                f"pixels_{batch}",
                smoke=smoke,
                dataset=str(path),
                network="pixel_mlp_prototype",
                batch_size=batch,
                steps=steps,
                checkpoint_every=steps,
                storage_device=device,
            ),
        }
        for batch in ((8, 32) if smoke else (8, 128))
    ]


def paper_network_rows(device: str, smoke: bool) -> list[dict]:
    """The paper preset's network (the action-query actor-critic at the preset's sizes, K = 4096), PEBC updates
    at the paper's batch 8 and at 256, on synthetic batches (the update's cost does not depend on the data)."""
    from pebc_torchrl.study import loss_timing as loss_throughput

    num_actions = 16 if smoke else resolve_config("paper").data.num_actions
    rows = []
    for batch in (8, 256):
        cfg = loss_throughput.Config(
            num_actions=[num_actions],
            batch_size=batch,
            rounds=1 if smoke else 3,
            iters=2 if smoke else 20,
            devices=[device],
            obs_dim=OBSERVATION_DIM,
        )
        times, errors, _ = loss_throughput.time_side_by_side(["pebc"], cfg, num_actions, batch, device, False)
        rows.append(
            {
                "section": "paper_network",
                "batch_size": batch,
                "num_actions": num_actions,
                **({"updates_per_s": 1 / times["pebc"]} if "pebc" in times else {"error": errors.get("pebc")}),
            }
        )
    return rows


def environment_rows(device: str, smoke: bool) -> list[dict]:
    suite = build_suite("train", num_scenes=16 if smoke else None)
    vocabulary = default_vocabulary(256)
    rows = []
    for batch in (16,) if smoke else (256, 4096):
        env = ToyDrivingEnv(suite, vocabulary=vocabulary, batch_size=(batch,), device=device, seed=0)
        td = env.reset()
        steps = 3 if smoke else 50
        actions = [env.action_spec.rand() for _ in range(steps + 2)]
        for i in range(2):
            td["action"] = actions[i]
            _, td = env.step_and_maybe_reset(td)
        _sync(device)
        start = time.perf_counter()
        for i in range(steps):
            td["action"] = actions[i + 2]
            _, td = env.step_and_maybe_reset(td)
        _sync(device)
        rows.append(
            {
                "section": "environment",
                "batch_size": batch,
                "decisions_per_s": batch * steps / (time.perf_counter() - start),
            }
        )
    return rows


def seed_rows(device: str, smoke: bool, dataset: str, work: Path) -> list[dict]:
    """Five seeds at the paper's batch of 8 (and the toy preset's 128): ``train_seeds`` against five ``train`` runs,
    eager and compiled (on CUDA ``torch.compile(mode="reduce-overhead")``: the batched update under CUDA graphs);
    seed-updates per second of each run's last logging window (compilation excluded)."""
    seeds, steps = (2, 8) if smoke else (5, 400)
    rows = []
    for batch in (8,) if smoke else (8, 128):
        for compiled in (False,) if smoke else (False, True):
            rates = {}
            for mode in ("batched", "sequential"):
                configs = [
                    resolve_config(
                        "smoke" if smoke else "toy",
                        algo="pebc",
                        dataset=dataset,
                        device=device,
                        seed=s,
                        steps=steps,
                        batch_size=batch,
                        compile=compiled,
                        eval_every=0,
                        final_eval=False,
                        checkpoint_every=steps,
                        log_every=max(1, steps // 4),
                        out=str(work / "seeds"),
                        run_name=f"{mode}_{batch}_{compiled}_{s}",
                    )
                    for s in range(seeds)
                ]
                with contextlib.redirect_stdout(io.StringIO()):
                    if mode == "batched":
                        rates[mode] = seeds * train_seeds(configs, progress=False)[0].metrics["train/updates_per_s"]
                    else:
                        rates[mode] = (
                            sum(train(c, progress=False).metrics["train/updates_per_s"] for c in configs) / seeds
                        )
                _sync(device)
            rows.append(
                {
                    "section": "seed_batching",
                    "seeds": seeds,
                    "steps": steps,
                    "batch_size": batch,
                    "compiled": compiled,
                    "batched_seed_updates_per_s": rates["batched"],
                    "sequential_seed_updates_per_s": rates["sequential"],
                    "ratio": rates["batched"] / rates["sequential"],
                }
            )
    return rows


def main(argv=None) -> dict:
    cfg = parse(Config, argv, description=__doc__)
    device = "cpu" if cfg.smoke else cfg.device
    start = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        dataset = m2_dataset(work, scenes=4 if cfg.smoke else 128, il_steps=20 if cfg.smoke else 1000)
        rows += loss_rows(device, cfg.smoke)
        rows += training_rows(device, cfg.smoke, dataset, work)
        rows += paper_network_rows(device, cfg.smoke)
        rows += environment_rows(device, cfg.smoke)
        rows += seed_rows(device, cfg.smoke, dataset, work)
        rows += pixel_rows(device, cfg.smoke, work)
    name = torch.cuda.get_device_name() if device.startswith("cuda") else "cpu"
    payload = {
        "command": command(),
        "machine": machine(),
        "device": device,
        "device_name": name,
        "smoke": cfg.smoke,
        "wall_s": time.perf_counter() - start,
        "rows": rows,
    }
    print(f"machine: {machine()}\ndevice: {name}\n")
    for row in rows:
        print(" | ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
    write_json(cfg.out, payload)
    return payload


if __name__ == "__main__":
    pin_kernels()
    main()
