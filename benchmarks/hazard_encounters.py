"""The hazard studies' encounter tables, counted again from their datasets (``pebc_torchrl.study.hazards``).

A study on a testbed with train hazards (``benchmarks/closed_loop.py --testbed v2h``) records what its datasets'
rollouts do at the hazards; this recounts that table from the same datasets (rebuilt identically where the cache has
none) under the current counting, without retraining any run, and writes it into the study's JSON (the command
beside it as ``hazard_encounters_command``).

    python benchmarks/hazard_encounters.py --studies benchmarks/results/closed_loop_v2h_12k.json \\
        benchmarks/results/closed_loop_v2h60_12k.json
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pebc_torchrl.cli import parse
from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.study.data import DATA, dataset
from pebc_torchrl.study.hazards import encounter_line, hazard_encounters
from pebc_torchrl.study.provenance import command, pin_kernels, print_header, read_json, write_json


@dataclass
class EncounterConfig:
    studies: list[str] = field(default_factory=lambda: ["benchmarks/results/closed_loop_v2h_12k.json"])
    """the studies' JSON files"""
    cache: str = "benchmarks/cache/closed_loop"
    """the studies' cache (their datasets)"""


def main(argv=None) -> dict:
    args = parse(EncounterConfig, argv, description=__doc__)
    print_header()
    tables = {}
    for path in args.studies:
        payload = read_json(path)
        size = {k: v for k, v in payload["sizes"].items() if k != "budget"}
        encounters = {}
        for group in sorted(DATA):
            if group in payload.get("data", {}):
                encounters[group] = hazard_encounters(OfflineDataset.load(dataset(DATA[group], size, Path(args.cache))))
                print(f"{path} {group}: {encounter_line(encounters[group]['all'])}")
        payload.update(hazard_encounters=encounters, hazard_encounters_command=command())
        write_json(path, payload)
        tables[path] = encounters
    return tables


if __name__ == "__main__":
    pin_kernels()
    main()
