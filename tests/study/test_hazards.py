"""The hazard world's study pieces: the hazard suite in every evaluation draw, and what the data does at the hazards."""

import pytest
import torch
from tensordict import TensorDict

from pebc_torchrl.envs import build_suite
from pebc_torchrl.envs.suites import hazard_meeting_ticks
from pebc_torchrl.study.hazards import OUTCOMES, classify_rollouts, encounter_rows, hazard_encounters
from pebc_torchrl.study.runs import suite_draws


def test_a_testbed_with_train_hazards_is_evaluated_on_the_hazard_suite_too():
    draws = suite_draws({"draws": 2, "runs": 1, "testbed": "v2h", "general": 2, "hazard": 3})
    assert [[s.name for s in draw] for draw in draws] == [["general", "safety", "hazard"]] * 2
    assert draws[1][2].seed == 1 and draws[1][2].num_scenes == 3
    assert [s.name for s in suite_draws({"draws": 1, "runs": 1, "testbed": "v2", "general": 2})[0]] == [
        "general",
        "safety",
    ]


def test_rollouts_are_classified_by_their_end_and_where_it_lies():
    kinds = classify_rollouts(
        event_end=torch.tensor([1, 2, 3, 0, 0]), passed=torch.tensor([True, True, False, True, False])
    )
    assert kinds == ["hit", "other_event", "other_event", "clean", "stopped"]  # off the road is no hit


def _rollout(rollout, scene, first_frame, rewards, event, end_pose, behaviour=0):
    n = len(rewards)
    events = torch.zeros(n, dtype=torch.long)
    events[-1] = event
    poses = torch.zeros(n, 3)
    poses[-1] = end_pose
    return TensorDict(
        {
            "rollout_id": torch.full((n,), rollout),
            "scene_id": torch.full((n,), scene),
            "frame": first_frame + torch.arange(n),
            "behavior_id": torch.full((n,), behaviour),
            "next": {"reward": torch.tensor(rewards).unsqueeze(-1), "event": events.unsqueeze(-1), "ego_pose": poses},
        },
        batch_size=[n],
    )


def test_encounters_are_the_rollouts_with_time_to_avoid_and_their_returns_are_discounted_from_the_first_decision():
    suite = build_suite("train", num_scenes=16, testbed="v2h")
    meeting = hazard_meeting_ticks(suite)
    hazard, regular = int((meeting >= 0).nonzero()[0]), int((meeting < 0).nonzero()[0])
    meet = suite.keyframe_poses[hazard, round(int(meeting[hazard]) / 5)]
    heading = torch.stack([meet[2].cos(), meet[2].sin()])
    ahead = torch.cat([meet[:2] + 3.0 * heading, meet[2:]])
    behind = torch.cat([meet[:2] - 3.0 * heading, meet[2:]])
    rows = torch.cat(
        [
            _rollout(0, hazard, 2, [-0.1, -0.2, -10.0], 1, ahead),  # hit
            _rollout(1, hazard, 2, [-0.5, -0.5, -0.5, -0.5], 0, ahead),  # clean
            _rollout(2, hazard, 2, [-3.0, -3.0], 0, behind),  # stopped
            _rollout(3, hazard, 2, [-1.0, -10.0], 2, ahead),  # off the road
            _rollout(4, hazard, 8, [-10.0], 1, ahead),  # starts at the meeting: no encounter
            _rollout(5, regular, 2, [-10.0], 1, ahead),  # no hazard
        ]
    )
    out = encounter_rows(rows, suite)
    assert out["rollout_id"].tolist() == [0, 1, 2, 3]
    assert [OUTCOMES[i] for i in out["outcome"].tolist()] == ["hit", "clean", "stopped", "other_event"]
    expected = [
        -0.1 - 0.9 * 0.2 - 0.81 * 10,
        -0.5 * (1 + 0.9 + 0.81 + 0.729),
        -3.0 * 1.9,
        -1.0 - 9.0,
    ]
    assert torch.allclose(out["return"], torch.tensor(expected), atol=1e-5)
    assert out["first_row"].tolist() == [0, 3, 7, 9]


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


def test_a_datasets_encounter_table_sums_to_its_encounters(hazard_dataset):
    table = hazard_encounters(hazard_dataset)
    suite = build_suite("train", num_scenes=8, testbed="v2h")
    expected = len(encounter_rows(hazard_dataset.transitions, suite)["rollout_id"])
    # one start per hazard scene leaves time to avoid (the scene's first): one encounter per hazard scene and sweep
    assert table["all"]["rollouts"] == expected == int((suite.category > 0).sum()) > 0
    assert abs(sum(table["all"][o] for o in OUTCOMES) - 1) < 1e-9
    assert table["random"]["rollouts"] == expected  # the one behaviour
    for outcome in OUTCOMES:
        assert (table["all"][f"return_{outcome}"] is None) == (table["all"][outcome] == 0)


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
        "hazard_encounters": {
            "*": {"all": {"rollouts": 10, "hit": 0.9, "clean": 0.1, "other_event": 0.0, "stopped": 0.0}}
        },
    }
    page = "\n".join(hazard_lines(payload, "closed_loop_v2h_12k"))
    assert "| PEBC normalised (alpha 1) |" in page and "10% pass it cleanly, 90% hit it" in page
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
