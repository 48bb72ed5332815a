"""Renders the results page (docs/results.md) and README's headline from the studies' JSON, between their markers.

    python benchmarks/render_results.py                 # rewrite the generated sections
    python benchmarks/render_results.py --check         # exit 1 if a page is not what the JSON renders

Nothing in the sections is typed by hand: the tables, the provenance, the verdict on each of the paper's
qualitative findings (a)-(e), of the testbed's options and fix (f)-(h) and of the paper's behaviour-policy claims
(i)-(l) are computed (``pebc_torchrl.study.results_page``, ``findings``, ``sections``) from the study's JSON
(``--results``); the paper's own numbers (``pebc_torchrl.study.paper``) are set beside ours.
A verdict compares means over seeds; "clearly" means the two 95% intervals do not overlap.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

from pebc_torchrl.cli import parse
from pebc_torchrl.study.provenance import pin_kernels, read_json
from pebc_torchrl.study.results_page import HEADLINE_BEGIN, HEADLINE_END, headline, render, splice
from pebc_torchrl.study.verdict import worlds


@dataclass
class RenderConfig:
    results: str = "benchmarks/results/closed_loop_v2.json"
    """benchmarks/closed_loop.py's JSON"""
    diagnostics: str = "benchmarks/results/value_diagnostics_v2.json"
    """benchmarks/value_diagnostics.py's JSON, rendered too when it exists"""
    turn_and_stop: str = "benchmarks/results/turn_and_stop_v2.json"
    """benchmarks/turn_and_stop.py's JSON, rendered too when it exists (empty: not rendered)"""
    baseline: str = "benchmarks/results/closed_loop.json"
    """a study's JSON on another testbed (e.g. v1's benchmarks/results/closed_loop.json), set side by side"""
    calibration: str = "benchmarks/results/calibration.json"
    """benchmarks/calibration.py's JSON, rendered too when it exists"""
    world_study: list[str] = field(
        default_factory=lambda: [
            "benchmarks/results/closed_loop_quick_highway.json",
            "benchmarks/results/closed_loop_quick_highway_h2.json",
        ]
    )
    """the studies on another world (benchmarks/closed_loop.py --world highway), set beside, those that exist"""
    world_calibration: str = "benchmarks/results/calibration_highway.json"
    """that world's calibration.py JSON, rendered with it when it exists"""
    world_sweeps: list[str] = field(
        default_factory=lambda: sorted(
            str(path) for path in Path("benchmarks/results").glob("calibration_highway_hround*.json")
        )
    )
    """that world's calibration sweeps (calibration.py --sweep), rendered with it, those that exist"""
    ladder: str = "benchmarks/results/schedule_ladder_toy.json.gz"
    """benchmarks/schedule_ladder.py's JSON, rendered when it exists (empty: not rendered)"""
    more_seeds: str = "benchmarks/results/schedule_ladder_toy_paper5.json.gz"
    """the ladder's rows rerun on more seeds (schedule_ladder.py --seeds 0 1 2 3 4 --out ...), rendered after it when
    it exists"""
    world_ladders: list[str] = field(
        default_factory=lambda: [
            "benchmarks/results/schedule_ladder_highway.json.gz",
            "benchmarks/results/schedule_ladder_highway_h2.json.gz",
        ]
    )
    """the budget ladders on the other world, each rendered after the study of its version, those that exist"""
    pixels: str = "benchmarks/results/closed_loop_v2_pixels.json"
    """the rows trained from the raster (closed_loop.py --observation pixels), set beside the study's, when it
    exists (empty: not rendered)"""
    budgeted: str = "benchmarks/results/closed_loop_v2_12k.json"
    """the main table at a longer budget (closed_loop.py --budget), rendered when it exists; README's headline
    reports it then (empty: not rendered)"""
    exact: str = "benchmarks/results/exact_mdps.json"
    """benchmarks/exact_mdps.py's JSON (the fixed points on finite MDPs), rendered when it exists"""
    hazard: str = "benchmarks/results/closed_loop_v2h_12k.json"
    """the study on the testbed where the pseudo-expert is wrong (closed_loop.py --testbed v2h), rendered when it
    exists"""
    phase: list[str] = field(
        default_factory=lambda: [
            "benchmarks/results/hazard_phase_v2h.json.gz",
            "benchmarks/results/hazard_phase_v2h_c30.json.gz",
        ]
    )
    """the hazard world's phase diagrams (benchmarks/hazard_phase.py; the paper's reward, then a relabelled slice),
    set after the hazard study where they exist"""
    plans: list[str] = field(
        default_factory=lambda: [
            "benchmarks/results/best_plans_v2h.json.gz",
            "benchmarks/results/best_plans_v2h_c30.json.gz",
        ]
    )
    """the best-plan tables (benchmarks/best_plans.py) the phase diagram's section opens with"""
    hazard_shares: list[str] = field(default_factory=lambda: ["benchmarks/results/closed_loop_v2h60_12k.json"])
    """the same rows on testbeds with other shares of hazard scenes (closed_loop.py --testbed v2h60), set beside
    the hazard study's where they exist"""
    guard: str = "benchmarks/results/guard_out_of_sample.json"
    """benchmarks/guard_out_of_sample.py's JSON, rendered when it exists"""
    own_data: str = "benchmarks/results/own_data.json"
    """benchmarks/own_data.py's JSON, read by the cross-world verdict when it exists"""
    readme: str = "docs/results.md"
    """the page whose results section is replaced"""
    headline: str = "README.md"
    """the page whose headline table ("Main results") is replaced (empty: none)"""
    check: bool = False
    """only check that the README is up to date"""


def _world_study(args) -> tuple[list[tuple[dict, str]], dict | None, tuple[dict, ...]] | None:
    studies = [study for study in (_optional(name, args.readme) for name in args.world_study) if study]
    if not studies:
        return None
    calibration = Path(args.world_calibration)
    return (
        studies,
        json.loads(calibration.read_text()) if args.world_calibration and calibration.exists() else None,
        tuple(json.loads(Path(s).read_text()) for s in args.world_sweeps if Path(s).exists()),
    )


def _optional(name: str, readme: str) -> tuple[dict, str] | None:
    """A JSON that is rendered when it exists, and its prefix relative to the page."""
    path = Path(name)
    if not name or not path.exists():
        return None
    prefix = path.with_name(path.name.removesuffix(".gz").removesuffix(".json"))
    return read_json(path), Path(os.path.relpath(prefix, Path(readme).parent)).as_posix()


def _hazard(args) -> tuple | None:
    """The hazard study's payload and prefix, and the other shares' studies that exist."""
    study = _optional(args.hazard, args.readme)
    shares = tuple(filter(None, (_optional(name, args.readme) for name in args.hazard_shares)))
    return (*study, shares) if study else None


def _phase(args) -> tuple:
    """The phase diagrams' payloads and prefixes that exist; the first opens with the best-plan tables."""
    found = [diagram for diagram in (_optional(name, args.readme) for name in args.phase) if diagram]
    plans = tuple(read_json(p) for p in args.plans if Path(p).exists())
    return tuple((*diagram, plans if i == 0 else ()) for i, diagram in enumerate(found))


def _verdict(args) -> list[dict]:
    """The cross-world verdict's rows, from the studies that exist (the main study at its longer budget when there is
    one, with the ladder's options at it; the hazard world; the highway study of its last version; own data)."""
    loaded = {
        name: _optional(path, args.readme)
        for name, path in (
            ("exact", args.exact),
            ("hazard", args.hazard),
            ("toy", args.budgeted),
            ("ladder", args.ladder),
            ("own", args.own_data),
        )
    }
    highway = [study for study in (_optional(name, args.readme) for name in args.world_study) if study]
    toy = loaded["toy"] or (json.loads(Path(args.results).read_text()), "")
    return worlds(
        exact=(loaded["exact"] or (None,))[0],
        hazard=(loaded["hazard"] or (None,))[0],
        toy=toy[0],
        toy_ladder=(loaded["ladder"] or (None,))[0],
        highway=highway[-1][0] if highway else None,
        own=(loaded["own"] or (None,))[0],
        phase=((_optional(args.phase[0], args.readme) or (None,))[0] if args.phase else None),
    )


def main(argv=None) -> int:
    args = parse(RenderConfig, argv, description=__doc__)
    verdict = _verdict(args)
    readme = Path(args.readme).read_text()
    diagnostics, diagnosis, calibration = Path(args.diagnostics), Path(args.turn_and_stop), Path(args.calibration)
    section = render(
        json.loads(Path(args.results).read_text()),
        json.loads(diagnostics.read_text()) if diagnostics.exists() else None,
        json.loads(diagnosis.read_text()) if args.turn_and_stop and diagnosis.exists() else None,
        prefix=Path(os.path.relpath(Path(args.results).with_suffix(""), Path(args.readme).parent)).as_posix(),
        baseline=json.loads(Path(args.baseline).read_text()) if args.baseline else None,
        calibration=json.loads(calibration.read_text()) if args.calibration and calibration.exists() else None,
        world_study=_world_study(args),
        ladder=_optional(args.ladder, args.readme),
        budgeted=_optional(args.budgeted, args.readme),
        world_ladders=tuple(filter(None, (_optional(name, args.readme) for name in args.world_ladders))),
        pixels=_optional(args.pixels, args.readme),
        more_seeds=_optional(args.more_seeds, args.readme),
        exact=_optional(args.exact, args.readme),
        hazard=_hazard(args),
        phase=_phase(args),
        verdict=verdict,
        guard=_optional(args.guard, args.readme),
    )
    pages = {args.readme: (readme, splice(readme, section))}
    if args.headline:
        page = Path(args.headline).read_text()
        budgeted, ladder = _optional(args.budgeted, args.readme), _optional(args.ladder, args.readme)
        reported = budgeted[0] if budgeted else json.loads(Path(args.results).read_text())
        pages[args.headline] = (
            page,
            splice(page, headline(reported, ladder[0] if ladder else None, verdict), HEADLINE_BEGIN, HEADLINE_END),
        )
    if args.check:
        stale = [path for path, (old, new) in pages.items() if old != new]
        for path in stale:
            old, new = (text.splitlines() + [""] for text in pages[path])
            first = next(n for n, (a, b) in enumerate(zip(old, new)) if a != b)
            print(
                f"{path}: the generated section is not what {args.results} renders (from line {first + 1}: "
                f"{new[first][:200]!r}); "
                "run python benchmarks/render_results.py",
                file=sys.stderr,
            )
        return 1 if stale else 0
    for path, (_, new) in pages.items():
        tmp = f"{path}.tmp"
        Path(tmp).write_text(new)
        os.replace(tmp, path)
        print(f"wrote the generated section of {path}")
    return 0


if __name__ == "__main__":
    pin_kernels()
    sys.exit(main())
