"""MkDocs hooks: the README is the site's home page (the CHANGELOG a page beside it), and the results files the docs
link to (``../benchmarks/results/...``, paths that work on the repository as well) are published beside them.

The Markdown sources stay as they are (their links resolve in the repository, a test checks it); only the
built site rewrites them.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent
RESULTS = "benchmarks/results"


def on_files(files, config):
    files.append(File.generated(config, "index.md", content=_home_page()))
    files.append(File.generated(config, "CHANGELOG.md", content=(ROOT / "CHANGELOG.md").read_text()))
    for path in sorted((ROOT / RESULTS).glob("*")):
        if path.suffix in (".md", ".png", ".json"):
            files.append(
                File(
                    f"{RESULTS}/{path.name}",
                    src_dir=str(ROOT),
                    dest_dir=config["site_dir"],
                    use_directory_urls=config["use_directory_urls"],
                )
            )
    return files


def on_page_markdown(markdown, page, config, files):
    if page.file.src_uri.startswith(RESULTS):
        return markdown
    return markdown.replace(f"](../{RESULTS}/", f"]({RESULTS}/")


def _home_page() -> str:
    # the README's links into docs/ point at the pages beside it on the site
    return (ROOT / "README.md").read_text().replace("](docs/", "](")
