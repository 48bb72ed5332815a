"""Where a result comes from: the machine line, the command line and the commit, and atomic JSON output.

Examples:
    >>> command().startswith("python ")
    True
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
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


def git_commit() -> str:
    """The checked-out commit, or "unknown" outside a git work tree."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return "unknown"
    return out.strip() or "unknown"


def print_header() -> None:
    print(f"machine: {machine()}")
    print(f"command: {command()}")


def write_json(path: str, payload) -> None:
    """Writes ``payload`` to ``path`` through a temporary file and a rename."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=2)
    os.replace(tmp, path)
    print(f"wrote {path}")
