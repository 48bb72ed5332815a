"""Every relative link of the README and the docs resolves to a file of the repository."""
import pathlib
import re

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


def test_the_docs_site_builds_strictly(tmp_path):
    """MkDocs (Material, mkdocstrings) with --strict: no broken link, no missing reference, no docstring that the
    API reference cannot read."""
    import os
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                            cwd=ROOT, capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert result.returncode == 0, result.stderr[-3000:]
    home = (tmp_path / "site" / "index.html").read_text()
    assert "pebc_torchrl" in home and 'href="loss/"' in home  # the README is the home page, its links rewritten
    api = (tmp_path / "site" / "api" / "objectives" / "index.html").read_text()
    assert "PEBCLoss" in api and "FQELoss" in api
    assert (tmp_path / "site" / "benchmarks" / "results" / "closed_loop_v2_tradeoff.png").exists()
