"""What every benchmark script shares: the machine line, the command line, atomic JSON output."""
from __future__ import annotations

import json
import os
import platform
import sys

import torch


def machine() -> str:
    """The machine a table was measured on, in words."""
    gpu = f", {torch.cuda.get_device_name()}" if torch.cuda.is_available() else ""
    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
            f"{torch.get_num_threads()} torch threads{gpu}")


def command() -> str:
    """The command that produced the output, to rerun it."""
    return " ".join(["python"] + sys.argv)


def print_header() -> None:
    print(f"machine: {machine()}")
    print(f"command: {command()}")


def m2_dataset(work, *, scenes: int, il_steps: int) -> str:
    """A small labelled VAD(0.2) + VAD(0.4) 1:1 dataset (the study's * mixture, 2 sweeps) under ``work``; its path."""
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    out = os.path.join(str(work), "dataset")
    build_dataset(DatasetConfig(mixture="vad:0.2=1,vad:0.4=1", sweeps=2, scenes=scenes, il_steps=il_steps, out=out,
                                cache=os.path.join(str(work), "il")), verbose=False)
    return out


def write_json(path: str, payload) -> None:
    """Writes ``payload`` to ``path`` through a temporary file and a rename."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=2)
    os.replace(tmp, path)
    print(f"wrote {path}")
