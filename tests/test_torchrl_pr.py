"""torchrl_pr/make_pr.py: the pull request's loss module is this package's loss, rewritten to stand inside TorchRL
(nothing of the package left, the same losses and ramp on the same batch), and its edits to a checkout's
``__init__.py`` and docs land once, where TorchRL's layout puts them. (Its tests in TorchRL's layout need a pytorch/rl
checkout: ``python torchrl_pr/make_pr.py <checkout> --test``, docs/loss.md.)"""

import importlib.util
import shutil
import sys
from pathlib import Path

import pytest
import torch
import torchrl.objectives
from torchrl.objectives import SoftUpdate, ValueEstimators

import pebc_torchrl
from pebc_torchrl.defaults import DEFAULT_GAMMA

ROOT = Path(__file__).resolve().parents[1]


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


make_pr = _load(ROOT / "torchrl_pr" / "make_pr.py", "make_pr")


def test_the_generated_module_is_the_package_loss(tmp_path, make_network, make_batch):
    text = make_pr.build_module()
    assert "pebc_torchrl" not in text and "from torchrl.objectives.common import LossModule" in text
    (tmp_path / "generated_pebc.py").write_text(text)
    generated = _load(tmp_path / "generated_pebc.py", "generated_pebc")
    assert generated.__all__ == ["ActorWeightRamp", "PEBCLoss"] and generated.DEFAULT_GAMMA == DEFAULT_GAMMA
    outs = []
    for module in (pebc_torchrl, generated):
        loss = module.PEBCLoss(make_network(7, obs_dim=5, seed=3), alpha=0.3, normalize_rl=True)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=0.8)
        SoftUpdate(loss, tau=0.1)
        module.ActorWeightRamp(loss, full_weight_at=100).step(40)
        outs.append(loss(make_batch(32, num_actions=7, obs_dim=5, seed=1)))
    for key in ("loss_critic", "loss_actor", "loss_bc", "actor_weight"):
        torch.testing.assert_close(outs[0][key], outs[1][key])


def _checkout(tmp_path: Path) -> Path:
    """A pytorch/rl checkout's files the pull request edits (the installed torchrl's objectives ``__init__``)."""
    checkout = tmp_path / "rl"
    objectives, docs = checkout / "torchrl" / "objectives", checkout / "docs" / "source" / "reference"
    objectives.mkdir(parents=True)
    (checkout / "test" / "objectives").mkdir(parents=True)
    docs.mkdir(parents=True)
    shutil.copyfile(Path(torchrl.objectives.__file__), objectives / "__init__.py")
    (docs / "objectives_offline.rst").write_text(
        "    DiscreteCQLLoss\n    IQLLoss\n    DiscreteIQLLoss\n    TD3BCLoss\n"
    )
    return checkout


@pytest.mark.slow  # TorchRL's formatters and linters in subprocesses: ~6 s (.ci/run runs it)
def test_the_new_files_pass_torchrls_pre_commit_hooks(tmp_path):
    """ufmt (black 22.3.0, usort 1.0.3), flake8 (bugbear, comprehensions, print) and pydocstyle, at TorchRL's pins,
    with the flake8 and pydocstyle sections of TorchRL's setup.cfg."""
    for tool in ("ufmt", "flake8", "pydocstyle"):
        pytest.importorskip(tool, reason="TorchRL's hooks: pip install -e '.[pr]'")
    checkout = _checkout(tmp_path)
    written = make_pr.write_pull_request(checkout)
    assert make_pr.check_hooks(checkout, [written[0], written[-1]]) == []
    # and a file they refuse is reported, not passed
    bad = checkout / "torchrl" / "objectives" / "bad.py"
    bad.write_text("def f( x ):\n  return x\n")
    findings = make_pr.check_hooks(checkout, [bad])
    assert [f.split(":")[0] for f in findings] == ["ufmt", "flake8", "pydocstyle"]


def test_the_description_follows_torchrls_template_and_reads_the_benchmarks():
    text = make_pr.pull_request_description()
    headings = [line for line in text.splitlines() if line.startswith("## ")]
    assert headings == [
        "## Description",
        "## Motivation and Context",
        "## Types of changes",
        "## Implemented Tasks",
        "## Checklist",
    ]
    assert "| PEBCLoss | " in text and "| DiscreteCQLLoss | " in text and "| PEBC* | " in text


@pytest.mark.slow  # ufmt formats the new files at each of the two writes: ~7 s (.ci/run runs it)
def test_the_checkouts_files_are_edited_once_in_torchrls_layout(tmp_path):
    pytest.importorskip("ufmt", reason="the new files are formatted by TorchRL's hooks: pip install -e '.[pr]'")
    checkout = _checkout(tmp_path)
    objectives, docs = checkout / "torchrl" / "objectives", checkout / "docs" / "source" / "reference"
    for _ in range(2):  # a second run changes nothing
        written = make_pr.write_pull_request(checkout)
    init = (objectives / "__init__.py").read_text()
    assert init.count("from torchrl.objectives.pebc import ActorWeightRamp, PEBCLoss") == 1
    assert init.index("torchrl.objectives.pebc import") < init.index("torchrl.objectives.pilco import")
    assert init.count('    "PEBCLoss",') == init.count('    "ActorWeightRamp",') == 1
    assert (docs / "objectives_offline.rst").read_text().splitlines() == [
        "    DiscreteCQLLoss",
        "    IQLLoss",
        "    DiscreteIQLLoss",
        "    PEBCLoss",
        "    ActorWeightRamp",
        "    TD3BCLoss",
    ]
    assert (checkout / "test" / "objectives" / "test_pebc.py").read_bytes() == (
        ROOT / "torchrl_pr" / "test_pebc.py"
    ).read_bytes() and len(written) == 4
    (docs / "objectives_offline.rst").write_text("Offline RL Methods\n")
    with pytest.raises(make_pr.PullRequestError, match="objectives_offline.rst: no line matches"):
        make_pr.write_pull_request(checkout)
    with pytest.raises(make_pr.PullRequestError, match="not a pytorch/rl checkout"):
        make_pr.write_pull_request(tmp_path / "elsewhere")
