"""Where a result comes from: the machine line, the command line and the commit, and atomic JSON output.

Examples:
    >>> command().startswith("python ")
    True
"""

from __future__ import annotations

import gzip
import json
import os
import platform
import subprocess
import sys

import torch


def pin_kernels() -> None:
    """Pins oneDNN to its AVX2 kernels (``ONEDNN_MAX_CPU_ISA``, unless set), before the first oneDNN kernel runs.

    The committed studies were computed there, and the AVX-512 kernels round float32 products otherwise, so on an
    AVX-512 machine the datasets (their k-means vocabulary first) would come out different, and every cached run,
    keyed by the data's content, would be run again. The benchmark scripts call it first thing; a library import
    does not (it would change its caller's process), and child processes inherit it.
    """
    os.environ.setdefault("ONEDNN_MAX_CPU_ISA", "AVX2")


def machine() -> str:
    """The machine a table was measured on, in words."""
    gpu = f", {torch.cuda.get_device_name()}" if torch.cuda.is_available() else ""
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
        f"{torch.get_num_threads()} torch threads{gpu}"
    )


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


#: results JSON up to this size is written indented (read by people), beyond it compact (read by the pages)
INDENTED_BYTES = 64_000


def write_json(path: str, payload) -> None:
    """Writes ``payload`` to ``path`` through a temporary file and a rename: indented JSON up to
    :data:`INDENTED_BYTES`, compact JSON beyond (a study's tables: a third less on disk), and compact JSON gzipped
    for a ``.json.gz`` path (a summary whose curves would weigh megabytes as text)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    compact = json.dumps(payload, separators=(",", ":"))
    if str(path).endswith(".gz"):
        data = gzip.compress(compact.encode(), compresslevel=9, mtime=0)
    else:
        indented = json.dumps(payload, indent=2)
        data = (indented if len(indented) <= INDENTED_BYTES else compact).encode()
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
    print(f"wrote {path}")


def read_json(path: str | os.PathLike):
    """The JSON at ``path`` (``.json`` or ``.json.gz``)."""
    with gzip.open(path, "rt") if str(path).endswith(".gz") else open(path) as f:
        return json.load(f)
