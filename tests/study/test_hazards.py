"""The hazard world's study pieces: the hazard suite in every evaluation draw, and what the data does at the hazards."""

import pytest
import torch

from pebc_torchrl.envs import build_suite
from pebc_torchrl.study.hazards import classify_rollouts, hazard_encounters
from pebc_torchrl.study.runs import suite_draws


def test_a_testbed_with_train_hazards_is_evaluated_on_the_hazard_suite_too():
    draws = suite_draws({"draws": 2, "runs": 1, "testbed": "v2h", "general": 2, "hazard": 3})
    assert [[s.name for s in draw] for draw in draws] == [["general", "safety", "hazard"]] * 2
    assert draws[1][2].seed == 1 and draws[1][2].num_scenes == 3
    assert [s.name for s in suite_draws({"draws": 1, "runs": 1, "testbed": "v2", "general": 2})[0]] == [
        "general",
        "safety",
    ]


def test_rollouts_are_classified_by_their_end_and_their_path():
    kinds = classify_rollouts(event_end=torch.tensor([1, 2, 0, 0]), lateral=torch.tensor([3.0, 0.2, 1.5, 0.9]))
    assert kinds == ["hit", "miss", "swerve", "miss"]  # off the road (2) is not a hit of the hazard


@pytest.fixture(scope="module")
def hazard_dataset(tmp_path_factory):
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    root = tmp_path_factory.mktemp("hazards")
    return build_dataset(
        DatasetConfig(
            mixture="random=1",
            sweeps=1,
            scenes=8,
            num_actions=16,
            out=str(root / "ds"),
            cache=str(root / "cache"),
            testbed="v2h",
        ),
        verbose=False,
    )


def test_encounters_count_the_rollouts_that_start_before_a_hazard(hazard_dataset):
    table = hazard_encounters(hazard_dataset)
    rows = hazard_dataset.transitions
    hazard = set((build_suite("train", num_scenes=8, testbed="v2h").category > 0).nonzero().flatten().tolist())
    assert hazard, "the first 8 train scenes of v2h hold no hazard"
    starts = {}
    for rollout, scene, frame in zip(rows["rollout_id"].tolist(), rows["scene_id"].tolist(), rows["frame"].tolist()):
        starts.setdefault(rollout, (scene, frame))
    expected = sum(1 for scene, frame in starts.values() if scene in hazard and frame <= 6)
    assert table["all"]["rollouts"] == expected > 0
    assert abs(table["all"]["hit"] + table["all"]["swerve"] + table["all"]["miss"] - 1) < 1e-9
    assert table["random"]["rollouts"] == expected  # the one behaviour


def _cell(mean, half=0.02):
    return {"mean": mean, "ci_low": mean - half, "ci_high": mean + half, "iqm": mean}


def _cells(**means):
    from pebc_torchrl.study.hazards import HAZARD_COLUMNS

    return {column: _cell(means.get(column, 0.5)) for column in HAZARD_COLUMNS}


def test_the_hazard_section_answers_from_the_cells():
    from pebc_torchrl.study.hazards import hazard_lines

    tables = {
        "main": {
            "IL classification (VADv2-like)": _cells(CR_haz=0.9),
            "IL + expert BC*": _cells(CR_haz=0.9, RC_haz=0.4, RC_gen=0.6),
            "PEBC*": _cells(CR_haz=0.2, RC_haz=0.1, RC_gen=0.1),  # safer by stopping: no
            "DiscreteCQL fixed*": _cells(CR_haz=0.5, RC_haz=0.45, RC_gen=0.62),
        },  # yes
        "option_normalize_rl": {"normalize_rl, alpha=1": _cells(CR_haz=0.88, RC_haz=0.4, RC_gen=0.6)},
    }  # too little
    payload = {
        "testbed": "v2h",
        "command": "python benchmarks/closed_loop.py --testbed v2h",
        "seeds": [0, 1],
        "machine": "test",
        "workers": 1,
        "commit": "0" * 40,
        "sizes": {"steps": 3000},
        "wall_s": 60.0,
        "tables": tables,
        "hazard_encounters": {"*": {"all": {"rollouts": 10, "hit": 0.9, "swerve": 0.1, "miss": 0.0}}},
    }
    page = "\n".join(hazard_lines(payload, "closed_loop_v2h_12k"))
    assert "| PEBC normalised (alpha 1) |" in page and "90% hit it, 10% swerve" in page
    assert "without losing route completion?** Yes: DiscreteCQL fixed* (" in page
    assert "PEBC*: CR_haz 0.20 [0.18, 0.22], clearly below BC's; RC_haz clearly below BC's" in page


def test_the_alpha_sweep_and_the_shares_of_hazard_scenes_read_from_the_cells():
    from pebc_torchrl.study.hazards import hazard_lines

    def payload(testbed, bc, pebc, alpha=None):
        tables = {"main": {"IL + expert BC*": _cells(CR_haz=bc), "PEBC*": _cells(CR_haz=pebc, RC_gen=0.2)}}
        if alpha:
            tables["alpha"] = {f"alpha={a:g}": _cells(CR_haz=c, RC_gen=0.3) for a, c in alpha.items()}
        return {
            "testbed": testbed,
            "command": "c",
            "seeds": [0, 1, 2],
            "machine": "m",
            "workers": 1,
            "commit": "0" * 40,
            "sizes": {},
            "wall_s": 60.0,
            "tables": tables,
            "ablation_seeds": [0, 1],
        }

    page = "\n".join(
        hazard_lines(
            payload("v2h", 0.9, 0.5, {0.0: 0.4, 0.1: 0.5, 1.0: 0.8}), "a", ((payload("v2h60", 0.95, 0.3), "b"),)
        )
    )
    assert "| PEBC alpha=0 |" in page and "seeds [0, 1]" in page
    assert "The lowest CR_haz is at alpha=0: 0.40 [0.38, 0.42] (clearly below BC's)" in page
    assert "without RC_gen clearly below its: none." in page  # BC's RC_gen is 0.5, theirs 0.3
    assert "testbed v2h: 30% of the train scenes" in page and "testbed v2h60: 60% of the train scenes" in page
    assert "| PEBC*, 60% | 0.30 [0.28, 0.32] |" in page
    assert "PEBC*: +0.40 at 30% (clearly below; RC_gen -0.30), +0.65 at 60% (clearly below; RC_gen -0.30)" in page
