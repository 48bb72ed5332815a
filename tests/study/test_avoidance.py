"""Datasets with a known share of clean avoidance: the replaced encounters replay their plans and pass cleanly, the
rest of the dataset is the source's, and the copy is written once."""

import pytest
import torch

from pebc_torchrl.data import OfflineDataset
from pebc_torchrl.envs import build_suite
from pebc_torchrl.study.avoidance import AVOID_BEHAVIOUR, with_avoidance
from pebc_torchrl.study.hazards import OUTCOMES, encounter_rows
from pebc_torchrl.study.plan_search import avoiding_plans, best_plans


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    from pebc_torchrl.data.build import DatasetConfig, build_dataset

    root = tmp_path_factory.mktemp("avoidance")
    data = build_dataset(
        DatasetConfig(
            mixture="random=1",
            sweeps=2,
            scenes=8,
            num_actions=16,
            out=str(root / "ds"),
            cache=str(root / "il"),
            testbed="v2h",
        ),
        verbose=False,
    )
    return data, root


def test_a_share_of_the_encounters_replays_the_avoiding_plans(source):
    data, root = source
    suite = build_suite("train", num_scenes=8, testbed="v2h")
    plans = avoiding_plans(best_plans(suite, data.vocabulary, beam=1))
    assert plans, "no avoiding plan in the first 8 scenes of v2h"
    before = encounter_rows(data.transitions, suite)
    replaceable = sum(int(s) in plans for s in before["scene"].tolist())
    share = min(0.5, replaceable / len(before["scene"]))
    path = with_avoidance(data.path, share, plans, root / "cache")
    copy = OfflineDataset.load(path)
    after = encounter_rows(copy.transitions, suite)
    replayed = copy.metadata["behaviors"].index(AVOID_BEHAVIOUR)
    mine = after["behavior_id"] == replayed
    assert int(mine.sum()) == round(share * len(before["scene"])) > 0
    assert all(OUTCOMES[o] == "clean" for o in after["outcome"][mine].tolist())  # a plan replays exactly
    # the same rollouts otherwise: their ids, and every row of the untouched ones
    assert torch.equal(torch.unique(copy.transitions["rollout_id"]), torch.unique(data.transitions["rollout_id"]))
    untouched = ~torch.isin(data.transitions["rollout_id"], after["rollout_id"][mine])
    kept = ~torch.isin(copy.transitions["rollout_id"], after["rollout_id"][mine])
    assert torch.equal(copy.transitions["action"][kept], data.transitions["action"][untouched])
    assert copy.labelled and copy.metadata["avoidance"]["replaced"] == int(mine.sum())
    assert with_avoidance(data.path, share, plans, root / "cache") == path  # written once
    assert with_avoidance(data.path, 0.0, plans, root / "cache") == data.path
    with pytest.raises(ValueError, match="only .* are in scenes with an avoiding plan"):
        with_avoidance(data.path, 1.0, {next(iter(plans)): plans[next(iter(plans))]}, root / "cache")
