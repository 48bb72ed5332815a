"""ActionVocabulary: k-means against analytic clusters and brute force, lookups, persistence, errors."""

import os
import pickle

import pytest
import torch

from pebc_torchrl import ActionVocabulary
from pebc_torchrl.vocabulary import _update_centres


def clustered(num_clusters=5, per_cluster=200, noise=0.05, seed=0):
    gen = torch.Generator().manual_seed(seed)
    centres = 5.0 + 10.0 * torch.randn(num_clusters, 6, 2, generator=gen)
    points = centres.repeat_interleave(per_cluster, 0)
    return centres, points + noise * torch.randn(points.shape, generator=gen)


def brute_nearest(traj, prototypes):
    flat = traj.reshape(-1, 1, prototypes.shape[1] * 2).double()
    d = (flat - prototypes.reshape(1, len(prototypes), -1).double()).pow(2).sum(-1)
    return d.argmin(-1).reshape(traj.shape[:-2])


def test_fit_recovers_separated_clusters():
    centres, points = clustered()
    vocab = ActionVocabulary.fit(points, num_actions=6, seed=0)
    assert torch.equal(vocab.prototypes[0], torch.zeros(6, 2))
    found = vocab.prototypes[1:]
    # each true centre has exactly one prototype within the noise level
    match = torch.cdist(centres.flatten(1), found.flatten(1)).argmin(-1)
    assert sorted(match.tolist()) == list(range(5))
    torch.testing.assert_close(found[match], centres, atol=0.05, rtol=0)
    assert vocab.metadata["mean_displacement_m"] < 0.1


def test_fit_is_a_lloyd_fixed_point_and_deterministic():
    gen = torch.Generator().manual_seed(3)
    points = torch.randn(2000, 6, 2, generator=gen).cumsum(1)
    vocab = ActionVocabulary.fit(points, num_actions=20, seed=7, iters=300, tol=0.0)
    flat, protos = points.flatten(1).double(), vocab.prototypes.flatten(1).double()
    assignment = brute_nearest(points, vocab.prototypes)
    for k in range(1, 20):
        members = flat[assignment == k]
        assert len(members) > 0
        torch.testing.assert_close(protos[k], members.mean(0), atol=1e-4, rtol=0)
    again = ActionVocabulary.fit(points, num_actions=20, seed=7, iters=300, tol=0.0)
    assert torch.equal(again.prototypes, vocab.prototypes)
    inertia = ((flat - protos[assignment]) ** 2).sum().item()
    assert vocab.metadata["inertia"] == pytest.approx(inertia, rel=1e-6)


def test_fit_without_stop_prototype():
    centres, points = clustered(num_clusters=4)
    vocab = ActionVocabulary.fit(points, num_actions=4, stop_prototype=False)
    assert vocab.prototypes.abs().sum(dim=(1, 2)).min() > 1.0  # no forced zero trajectory


def test_empty_clusters_are_reseeded_with_the_farthest_points():
    points = torch.tensor([[0.0, 0.0], [0.1, 0.0], [10.0, 0.0]])
    centres = torch.tensor([[0.0, 0.0], [0.05, 0.0], [100.0, 100.0]])
    assignment = torch.tensor([1, 1, 1])
    sqdist = torch.tensor([0.0025, 0.0025, 99.9])
    new = _update_centres(points, assignment, sqdist, centres, num_fixed=1)
    torch.testing.assert_close(new[0], centres[0])  # the fixed stop prototype stays
    torch.testing.assert_close(new[1], points.mean(0))
    torch.testing.assert_close(new[2], points[2])  # empty -> the farthest point


def test_nearest_and_distance_match_brute_force():
    gen = torch.Generator().manual_seed(1)
    vocab = ActionVocabulary(torch.randn(300, 6, 2, generator=gen))
    traj = torch.randn(3, 4, 6, 2, generator=gen)
    assert vocab.nearest(traj).shape == (3, 4)
    assert torch.equal(vocab.nearest(traj), brute_nearest(traj, vocab.prototypes))
    a, b = torch.randint(300, (50,), generator=gen), torch.randint(300, (50,), generator=gen)
    expected = ((vocab.prototypes[a] - vocab.prototypes[b]) ** 2).sum(-1).mean(-1)
    torch.testing.assert_close(vocab.distance(a, b), expected)
    assert torch.equal(vocab.nearest(vocab.prototypes), torch.arange(300))


@pytest.mark.parametrize("elements", [1, 12 * 7, 1 << 18, 1 << 24])
def test_the_fit_is_the_same_in_any_chunking(monkeypatch, elements):
    """Chunks of one row, of 7 rows, the CPU's cache-sized and the GPU's 64 MB blocks: the same vocabulary."""
    from pebc_torchrl import vocabulary

    _, points = clustered(num_clusters=12, per_cluster=100, noise=2.0)
    reference = ActionVocabulary.fit(points, 12, seed=0)
    monkeypatch.setattr(vocabulary, "_CHUNK_ELEMENTS", {"cpu": elements})
    assert vocabulary._chunk_rows(len(points), 12, torch.device("cpu")) == max(1, min(len(points), elements // 12))
    assert torch.equal(ActionVocabulary.fit(points, 12, seed=0).prototypes, reference.prototypes)


def test_save_load_round_trip(tmp_path):
    _, points = clustered()
    vocab = ActionVocabulary.fit(points, num_actions=6, seed=2)
    path = tmp_path / "vocab.pt"
    vocab.save(path)
    assert os.listdir(tmp_path) == ["vocab.pt"]  # no temporary file left behind
    loaded = ActionVocabulary.load(path)
    assert torch.equal(loaded.prototypes, vocab.prototypes)
    assert loaded.metadata == vocab.metadata and loaded.dt == 0.5
    assert loaded.metadata["seed"] == 2 and loaded.metadata["num_actions"] == 6


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_load_refuses_bad_files(tmp_path):
    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as f:
        pickle.dump({"format": "pebc_torchrl.ActionVocabulary", "x": _Evil()}, f)
    with pytest.raises(ValueError, match="not a readable vocabulary"):
        ActionVocabulary.load(evil)
    other = tmp_path / "other.pt"
    torch.save({"prototypes": torch.zeros(2, 6, 2)}, other)
    with pytest.raises(ValueError, match="not a pebc_torchrl.ActionVocabulary"):
        ActionVocabulary.load(other)
    newer = tmp_path / "newer.pt"
    torch.save(
        {
            "format": "pebc_torchrl.ActionVocabulary",
            "format_version": 99,
            "prototypes": torch.zeros(2, 6, 2),
            "dt": 0.5,
            "metadata_json": "{}",
        },
        newer,
    )
    with pytest.raises(ValueError, match="newer"):
        ActionVocabulary.load(newer)
    truncated = tmp_path / "truncated.pt"
    ActionVocabulary(torch.zeros(2, 6, 2)).save(truncated)
    truncated.write_bytes(truncated.read_bytes()[:50])
    with pytest.raises(ValueError, match="not a readable"):
        ActionVocabulary.load(truncated)


def test_bad_input():
    good = torch.randn(100, 6, 2)
    nan = good.clone()
    nan[3, 2, 1] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        ActionVocabulary.fit(nan, 4)
    with pytest.raises(ValueError, match=r"\[\.\.\., T, 2\]"):
        ActionVocabulary.fit(torch.randn(100, 6, 3), 4)
    with pytest.raises(ValueError, match="larger than the number of trajectories"):
        ActionVocabulary.fit(good[:3], 10)
    vocab = ActionVocabulary(torch.randn(5, 6, 2))
    with pytest.raises(ValueError, match="T=8"):
        vocab.nearest(torch.randn(2, 8, 2))
    with pytest.raises(ValueError, match="int64"):
        vocab.distance(torch.zeros(2), torch.zeros(2))
    with pytest.raises(ValueError, match=r"\[0, 5\)"):
        vocab.distance(torch.tensor([5]), torch.tensor([0]))


def test_fit_is_the_same_whatever_the_callers_threads():
    # two threads split k-means' float32 sums otherwise, and 20,000 futures x K = 256 then end in another optimum
    futures = torch.randn(20_000, 6, 2, generator=torch.Generator().manual_seed(0)).cumsum(1)
    before = torch.get_num_threads()
    fits = []
    try:
        for threads in (2, 1):
            torch.set_num_threads(threads)
            fits.append(ActionVocabulary.fit(futures, 256, seed=0).prototypes)
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(before)
    assert torch.equal(fits[0], fits[1])
