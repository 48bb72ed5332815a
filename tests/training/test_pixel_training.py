"""From pixels end to end: every loss trains a pixel network unchanged, and its checkpoint drives the closed loop."""
import pytest
import torch

from pebc_torchrl.envs import build_suite
from pebc_torchrl.evaluation import evaluate
from pebc_torchrl.training import load_policy, resolve_config, train


@pytest.mark.parametrize("network", ["pixel_mlp_prototype", "pixel_action_query"])
def test_the_losses_are_encoder_agnostic(pixel_dataset, tmp_path, network):
    for algo in ("pebc", "cql", "iql") if network == "pixel_mlp_prototype" else ("pebc",):
        cfg = resolve_config("smoke", algo=algo, dataset=str(pixel_dataset.path), network=network, steps=3,
                             final_eval=False, out=str(tmp_path), run_name=f"{algo}_{network}", hidden_dim=32)
        result = train(cfg, progress=False)
        losses = [v for k, v in result.metrics.items() if k.startswith("train/loss_")]
        assert losses and all(torch.isfinite(torch.tensor(losses)))
        state = torch.load(result.run_dir / "checkpoint.pt", weights_only=False)
        assert any(".encoder.net." in key for key in state["network"])  # the CNN trained with the heads


def test_a_pixel_checkpoint_renders_its_rasters_in_closed_loop(pixel_dataset, tmp_path):
    cfg = resolve_config("smoke", algo="expert_bc", dataset=str(pixel_dataset.path), network="pixel_mlp_prototype",
                         steps=3, final_eval=False, out=str(tmp_path), run_name="bc", hidden_dim=32, frame_stack=3)
    run = train(cfg, progress=False)
    policy, vocabulary, loaded = load_policy(run.run_dir / "checkpoint.pt")
    assert loaded.frame_stack == 3 and policy.frame_stack == 3
    result = evaluate(policy, vocabulary=vocabulary, suites=(build_suite("general", num_scenes=2),))
    assert result.metrics["general"]["episodes"] == 2 and 0 <= result.metrics["general"]["RC"] <= 1
    from pebc_torchrl.envs.world import get_world

    with pytest.raises(ValueError, match="a pixel policy needs rasters, which the highway world does not render"):
        pytest.importorskip("highway_env")
        evaluate(policy, vocabulary=vocabulary, suites=(get_world("highway").build_suite("general", num_scenes=1),),
                 expected_world="highway", expected_testbed="h1")
