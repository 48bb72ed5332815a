"""Every relative link of the README and the docs resolves to a file of the repository."""

import pathlib
import re

import pytest
from support import load_script

ROOT = pathlib.Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_every_relative_link_resolves():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    assert len(pages) >= 6
    broken = []
    for page in pages:
        for target in LINK.findall(page.read_text()):
            if "://" not in target and not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not broken, broken


@pytest.mark.slow
def test_the_docs_site_builds_strictly(tmp_path):
    """MkDocs (Material, mkdocstrings) with --strict: no broken link, no missing reference, no docstring that the
    API reference cannot read."""
    pytest.importorskip("mkdocs", reason='the docs site needs the docs extra (pip install -e ".[docs]")')
    import os
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    home = (tmp_path / "site" / "index.html").read_text()
    assert "pebc_torchrl" in home and 'href="loss/"' in home  # the README is the home page, its links rewritten
    api = (tmp_path / "site" / "api" / "objectives" / "index.html").read_text()
    assert "PEBCLoss" in api and "FQELoss" in api
    assert (tmp_path / "site" / "benchmarks" / "results" / "closed_loop_v2_tradeoff.png").exists()


def _page_code(page: pathlib.Path, heading: str) -> str:
    """The first ```python block after ``heading`` in ``page``."""
    text = page.read_text()
    return text[text.index(heading) :].split("```python\n", 1)[1].split("```", 1)[0]


def test_the_own_data_page_runs_as_written(capsys):
    """docs/own_data.md's example, executed verbatim: a TorchRL buffer of Acrobot-v1 becomes a dataset with its own
    rewards, and PEBC and DiscreteCQL train on it through train() with the page's evaluation."""
    exec(compile(_page_code(ROOT / "docs" / "own_data.md", "## A runnable example"), "own_data.md", "exec"), {})
    lines = capsys.readouterr().out.splitlines()
    assert any(line.endswith("labelled=False) user") for line in lines)
    returns = {line.split()[0]: float(line.split()[1]) for line in lines if line.split()[0] in ("pebc", "cql")}
    assert set(returns) == {"pebc", "cql"} and all(-500 <= r < 0 for r in returns.values())


def test_the_own_data_page_quotes_the_committed_benchmark():
    import json

    own_data = load_script("own_data")

    payload = json.loads((ROOT / "benchmarks" / "results" / "own_data.json").read_text())
    page = (ROOT / "docs" / "own_data.md").read_text()
    assert f"{own_data.BEGIN}\n{own_data.tables(payload)}\n{own_data.END}" in page


def test_the_readme_loop_is_the_toy_preset():
    """The README's hand-written loop and train()'s toy preset: one set of settings (a user copies the loop)."""
    import re

    from pebc_torchrl.training import resolve_config

    text = (ROOT / "README.md").read_text()
    loop = text[text.index("## Use the loss in your own pipeline") :]
    loop = loop[loop.index("```python") : loop.index("```\n", loop.index("```python") + 9)]
    cfg = resolve_config("toy")

    def number(pattern):
        return float(re.search(pattern, loop).group(1))

    assert cfg.network.kind == "mlp_prototype" and "prototypes=prototypes" in loop
    assert number(r"hidden_dim=(\d+)") == cfg.network.hidden_dim and number(r"alpha=([\d.e-]+)") == cfg.loss.alpha
    assert number(r"gamma=([\d.e-]+)") == cfg.loss.gamma and number(r"tau=([\d.e-]+)") == cfg.loss.tau
    assert number(r"w_init=([\d.e-]+)") == cfg.ramp.init and number(r"rho=([\d.e-]+)") == cfg.ramp.rho
    assert number(r"lr=([\d.e-]+)") == cfg.optim.lr and number(r"weight_decay=([\d.e-]+)") == cfg.optim.weight_decay
    assert cfg.optim.cosine and number(r"T_max=(\d+)") == number(r"range\((\d+)\)") == cfg.run.steps
    assert (
        number(r"replay_buffer\((\d+)\)") == cfg.data.batch_size
        and number(r"clip_grad_norm_\(.*?, ([\d.]+)\)") == cfg.optim.grad_clip
    )


def test_the_release_is_one_number_in_the_package_the_readme_and_the_changelog():
    import re

    from pebc_torchrl import __version__

    readme = (ROOT / "README.md").read_text()
    assert re.search(r"version = \{([\d.]+)\}", readme).group(1) == __version__
    changelog = (ROOT / "CHANGELOG.md").read_text()
    assert re.findall(r"^## \[([\d.]+)\]", changelog, flags=re.M)[0] == __version__  # the newest entry
