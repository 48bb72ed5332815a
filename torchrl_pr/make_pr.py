"""What a pull request adding PEBC to pytorch/rl holds, written into a checkout of it, and its tests run against the
installed torchrl.

The loss module is generated from this package's own source (``pebc_torchrl/objectives/{batch,pebc,ramp}.py``), so
the pull request and the package never drift apart: their imports become TorchRL's, the project's default discount
a constant, and every reference to ``pebc_torchrl`` TorchRL's name (a source line the rewrite does not expect stops
the script, naming it). Into the checkout go:

- ``torchrl/objectives/pebc.py``: ``PEBCLoss``, ``ActorWeightRamp`` and the input checks they use;
- ``torchrl/objectives/__init__.py``: their import and ``__all__`` entries;
- ``docs/source/reference/objectives_offline.rst``: both in the offline losses' autosummary;
- ``test/objectives/test_pebc.py``: the tests, in TorchRL's layout (``LossModuleTestBase``, ``torchrl.testing``).

Usage::

    git clone https://github.com/pytorch/rl /tmp/rl
    python torchrl_pr/make_pr.py /tmp/rl                          # write the change (git -C /tmp/rl diff)
    python torchrl_pr/make_pr.py /tmp/rl --test                   # and run its tests on the installed torchrl
    python torchrl_pr/make_pr.py /tmp/rl --test -- -k formulas    # pytest's options after --
    python torchrl_pr/make_pr.py /tmp/rl --patch pebc.patch       # and save it as a patch (git apply pebc.patch)

``--test`` runs ``test/objectives/test_pebc.py`` from the checkout, and the module's docstring examples, against the
torchrl installed here (0.15): a copy of the installed package in a temporary folder, with the new module and the
``__init__`` entries added the same way, first on ``PYTHONPATH``; the checkout's own torchrl (which would need its C++
extensions built) is not imported.
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ROOT / "pebc_torchrl" / "objectives"
HERE = Path(__file__).resolve().parent

HEADER = """# Copyright (c) Meta Platforms, Inc. and affiliates.
#
# This source code is licensed under the MIT license found in the
# LICENSE file in the root directory of this source tree.
"""
#: (module, the top-level names taken from it): the loss, its input checks, the ramp (not the studies' helpers)
PIECES = (
    ("batch", ("NonFiniteInputError", "get_key", "check_transitions", "action_index", "check_ranges")),
    ("ramp", ("actor_weight", "full_bc_weight", "ActorWeightRamp")),
    ("pebc", None),
)
#: the rewrites of the package's names, each expected at least once
RENAMES = (
    (":class:`~pebc_torchrl.objectives.ramp.ActorWeightRamp`", ":class:`~torchrl.objectives.ActorWeightRamp`"),
    (":class:`~pebc_torchrl.PEBCLoss`", ":class:`~torchrl.objectives.PEBCLoss`"),
    ("from pebc_torchrl import ActorWeightRamp, PEBCLoss", "from torchrl.objectives import ActorWeightRamp, PEBCLoss"),
    # the package imports TorchRL's from outside; inside torchrl.objectives the class comes from its module
    ("from torchrl.objectives import LossModule", "from torchrl.objectives.common import LossModule"),
)


#: TorchRL's pre-commit hooks for the new files, at the versions its .pre-commit-config.yaml pins (the ``pr`` extra)
HOOKS = (
    "ufmt==2.8.0",
    "black==22.3.0",
    "usort==1.0.3",
    "libcst==1.0.1",
    "flake8==6.1.0",
    "flake8-bugbear==22.10.27",
    "flake8-comprehensions==3.10.1",
    "flake8-print==4.0.1",
    "pydocstyle==6.3.0",
)
#: the flake8 and pydocstyle sections of TorchRL's setup.cfg, for a checkout without one (a test's)
TORCHRL_SETUP_CFG = """[flake8]
max-line-length = 79
ignore = E203, E402, W503, W504, E501, E231
per-file-ignores =
    __init__.py: F401, F403, F405
    test_*.py: F841, E731, E266
extend-select = B901, C401, C408, C409

[pydocstyle]
match = .*\\.py
convention = google
add-ignore = D100, D104, D105, D107, D102
"""


class PullRequestError(RuntimeError):
    """A source or a checkout the script cannot rewrite as it expects (the message names the line or the file)."""


def _pieces(name: str, keep: tuple[str, ...] | None) -> tuple[list[str], str]:
    """(import statements, body) of one source module: its imports apart, its docstring and ``__all__`` dropped,
    only ``keep``'s definitions (all of them when None)."""
    text = (SOURCES / f"{name}.py").read_text()
    tree, lines = ast.parse(text), text.splitlines()
    imports, body = [], []
    for node in tree.body:
        segment = "\n".join(lines[node.lineno - 1 - len(getattr(node, "decorator_list", [])) : node.end_lineno])
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            imports.append(segment)
        elif isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and node is tree.body[0]:
            continue  # the module's docstring
        elif isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in node.targets):
            continue
        else:
            defined = getattr(node, "name", None)
            if keep is None or defined in keep:
                body.append(segment)
    return imports, "\n\n\n".join(body)


def _import_block(statements: list[str]) -> str:
    """The statements merged by module, in TorchRL's order (``__future__``, the standard library, the rest; each
    alphabetical)."""
    plain, named = set(), {}
    for statement in statements:
        node = ast.parse(statement).body[0]
        if isinstance(node, ast.Import):
            plain |= {alias.name for alias in node.names}
        else:
            named.setdefault(node.module, set()).update(alias.name for alias in node.names)
    groups: list[list[str]] = [[], [], []]
    for module in plain:
        groups[1 if module.split(".")[0] in sys.stdlib_module_names else 2].append(f"import {module}")
    for module, names in named.items():
        group = 0 if module == "__future__" else 1 if module.split(".")[0] in sys.stdlib_module_names else 2
        groups[group].append(f"from {module} import {', '.join(sorted(names, key=str.lower))}")
    key = lambda line: line.split()[1].lower()  # noqa: E731 (the module's name)
    return "\n\n".join("\n".join(sorted(g, key=key)) for g in groups if g)


def build_module() -> str:
    """The text of ``torchrl/objectives/pebc.py``: the loss's module docstring, one import block, the input checks,
    the ramp and the loss, with every ``pebc_torchrl`` name rewritten."""
    docstring = ast.get_docstring(ast.parse((SOURCES / "pebc.py").read_text()), clean=False)
    imports, bodies = [], []
    for name, keep in PIECES:
        lines, body = _pieces(name, keep)
        imports += [line for line in lines if line not in imports]
        bodies.append(body)
    internal = [line for line in imports if "pebc_torchrl" in line]
    expected = {
        "from pebc_torchrl.objectives.batch import action_index, check_ranges, check_transitions, get_key",
        "from pebc_torchrl.defaults import DEFAULT_GAMMA",
    }
    if set(internal) != expected:
        raise PullRequestError(f"unexpected package imports in the loss's sources: {sorted(set(internal) - expected)}")
    text = "\n".join(
        [
            HEADER.rstrip(),
            f'"""{docstring}"""',
            _import_block([line for line in imports if line not in internal]),
            "",
            '__all__ = ["ActorWeightRamp", "PEBCLoss"]',
            "",
            "#: the paper's discount (0.5 s decisions: a 5 s horizon); TorchRL's losses default to 0.99",
            "DEFAULT_GAMMA = 0.9",
            "",
            "",
            "\n\n\n".join(bodies),
            "",
        ]
    )
    for old, new in RENAMES:
        if old not in text:
            raise PullRequestError(f"the loss's sources no longer hold {old!r}: update RENAMES in {__file__}")
        text = text.replace(old, new)
    left = [line for line in text.splitlines() if "pebc_torchrl" in line]
    if left:
        raise PullRequestError(f"a reference to the package the pull request cannot hold: {left[0].strip()!r}")
    return text


def _insert(text: str, anchor: str, line: str, where: str, path: Path) -> str:
    """``text`` with ``line`` before or after the line matching ``anchor`` (unchanged when already there)."""
    if line.strip() in (existing.strip() for existing in text.splitlines()):
        return text
    match = re.search(anchor, text, flags=re.M)
    if match is None:
        raise PullRequestError(f"{path}: no line matches {anchor!r}; the checkout's layout changed")
    at = match.start() if where == "before" else text.index("\n", match.end()) + 1
    return text[:at] + line + "\n" + text[at:]


def add_exports(init: Path) -> None:
    """The import and the ``__all__`` entries of ``PEBCLoss`` and ``ActorWeightRamp`` in an objectives
    ``__init__.py`` (TorchRL's import block is alphabetical: before ``pilco``)."""
    text = init.read_text()
    text = _insert(
        text,
        r"^from torchrl\.objectives\.pilco import",
        "from torchrl.objectives.pebc import ActorWeightRamp, PEBCLoss",
        "before",
        init,
    )
    text = _insert(text, r'^    "A2CLoss",$', '    "ActorWeightRamp",', "after", init)
    text = _insert(text, r'^    "PPOLoss",$', '    "PEBCLoss",', "before", init)
    init.write_text(text)


def _tool(module: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    if importlib.util.find_spec(module) is None:
        raise PullRequestError(
            f"{module} is not installed: TorchRL's pre-commit hooks run at its pinned versions "
            f"(pip install -e '.[pr]': {' '.join(HOOKS)})"
        )
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, cwd=cwd)


def format_files(paths: list[Path]) -> None:
    """Formats new files as TorchRL's ufmt hook does (usort, then black, at TorchRL's pinned versions)."""
    out = _tool("ufmt", "format", *map(str, paths))
    if out.returncode != 0:
        raise PullRequestError(f"ufmt could not format {[str(p) for p in paths]}: {out.stderr.strip()[-500:]}")


def check_hooks(checkout: Path, paths: list[Path]) -> list[str]:
    """The findings of TorchRL's ufmt (check), flake8 and pydocstyle hooks on ``paths``, with the checkout's
    setup.cfg (TorchRL's own sections where it has none); empty when they pass."""
    config = checkout / "setup.cfg"
    if not config.exists():
        config = Path(tempfile.mkdtemp(prefix="torchrl_cfg_")) / "setup.cfg"
        config.write_text(TORCHRL_SETUP_CFG)
    files = [str(p) for p in paths]
    library = [str(p) for p in paths if "torchrl" in p.relative_to(checkout).parts[:1]]  # pydocstyle: torchrl/
    findings = []
    for name, args in (
        ("ufmt", ("check", *files)),
        ("flake8", (f"--config={config}", *files)),
        ("pydocstyle", (f"--config={config}", *library)),
    ):
        out = _tool(name, *args, cwd=checkout)
        if out.returncode != 0:
            findings.append(f"{name}: {(out.stdout + out.stderr).strip()}")
    return findings


def write_pull_request(checkout: Path) -> list[Path]:
    """Writes the change into ``checkout`` (a pytorch/rl working tree), the new files formatted as TorchRL's hooks
    want them; returns the files it wrote."""
    objectives = checkout / "torchrl" / "objectives"
    if not (objectives / "__init__.py").exists():
        raise PullRequestError(f"{checkout}: not a pytorch/rl checkout (no torchrl/objectives/__init__.py)")
    module = objectives / "pebc.py"
    module.write_text(build_module())
    add_exports(objectives / "__init__.py")
    docs = checkout / "docs" / "source" / "reference" / "objectives_offline.rst"
    text = _insert(docs.read_text(), r"^    DiscreteIQLLoss$", "    PEBCLoss", "after", docs)
    docs.write_text(_insert(text, r"^    PEBCLoss$", "    ActorWeightRamp", "after", docs))
    test = checkout / "test" / "objectives" / "test_pebc.py"
    shutil.copyfile(HERE / "test_pebc.py", test)
    format_files([module, test])
    return [module, objectives / "__init__.py", docs, test]


def pull_request_description(results: Path = ROOT / "benchmarks" / "results") -> str:
    """The pull request's text in TorchRL's template (.github/PULL_REQUEST_TEMPLATE.md), its numbers read from this
    project's committed benchmarks: the loss's speed beside DiscreteCQL's and DiscreteIQL's, and the closed-loop
    study's rows."""
    import json

    speed = [r for r in json.loads((results / "loss_throughput.json").read_text()) if not r["compiled"]]
    pebc = next(r for r in speed if r["loss"] == "pebc")
    rows = [r for r in speed if r["batch_size"] == pebc["batch_size"] and r["num_actions"] == pebc["num_actions"]]
    names = {
        "pebc": "PEBCLoss",
        "dcql_fixed": "DiscreteCQLLoss (target fixed)",
        "dcql_stock": "DiscreteCQLLoss",
        "diql": "DiscreteIQLLoss",
    }
    speed_lines = [
        f"| {names.get(r['loss'], r['loss'])} | {r['updates_per_s']:.1f} | {r['ratio_to_pebc']:.2f} |" for r in rows
    ]
    study = json.loads((results / "closed_loop_v2.json").read_text())
    main = study["tables"]["main"]
    study_lines = [
        f"| {name} | {main[name]['SRC']['mean']:.3f} | {main[name]['RC_gen']['mean']:.3f} | "
        f"{main[name]['CR_safe']['mean']:.3f} |"
        for name in ("IL + expert BC*", "PEBC*", "PEBC†", "DiscreteCQL fixed*", "DiscreteIQL*")
        if name in main
    ]
    return "\n".join(
        [
            "## Description",
            "",
            "Adds `PEBCLoss` and `ActorWeightRamp` (`torchrl/objectives/pebc.py`): the offline actor-critic loss of "
            "*Pseudo-Expert Regularized Offline RL for End-to-End Autonomous Driving* (Noguchi & Yamamoto, CVPR 2026 "
            "Findings, arXiv 2512.18662) for a discrete action vocabulary: a TD critic against an EMA target network, "
            "an off-policy policy-gradient actor (exact over the vocabulary, or the paper's sampled form), behaviour "
            "cloning toward a pseudo-expert action (or the dataset's), and the paper's exponential actor-weight ramp, "
            "as a `SoftUpdate`-like stepper whose state lives in the loss's buffers.",
            "",
            "API: `PEBCLoss(network, *, alpha=0.1, bc_target='pseudo_expert', actor_objective='expected', ...)`, with "
            "`network` one `TensorDictModule` writing `logits` and `action_value` [*B, K]; keys through "
            "`_AcceptedKeys` and `set_keys`; `make_value_estimator` (TD0, TD1, TD(lambda); GAE and V-trace refused: "
            "the critic is Q(s, a)); `loss_critic`, `loss_actor`, `loss_bc` and detached diagnostics; priority "
            "weights and loss masks through `_reduce_loss`. Docs: the offline losses' autosummary.",
            "",
            "## Motivation and Context",
            "",
            "The paper's code is not public; this is the loss of the first public implementation (pebc_torchrl), "
            "where it is tested against exact solutions of small MDPs and benchmarked in closed loop against "
            "TorchRL's DiscreteCQLLoss and DiscreteIQLLoss on the same data and network.",
            "",
            "- [ ] I have raised an issue to propose this change ([required](CONTRIBUTING.md) for new features and bug "
            "fixes)",
            "",
            "## Types of changes",
            "",
            "- [ ] Bug fix (non-breaking change which fixes an issue)",
            "- [x] New feature (non-breaking change which adds core functionality)",
            "- [ ] Breaking change (fix or feature that would cause existing functionality to change)",
            "- [x] Documentation (update in the documentation)",
            "- [ ] Example (update in the folder of examples)",
            "",
            "## Implemented Tasks",
            "",
            "- [x] `torchrl/objectives/pebc.py`: `PEBCLoss`, `ActorWeightRamp`; exported from `torchrl.objectives`",
            "- [x] `test/objectives/test_pebc.py`: TorchRL's loss mechanics (`LossModuleTestBase`), every value "
            "estimator, gradient isolation of each term, the target network used, the formulas against a plain-torch "
            "reference, weighted reduction",
            "- [x] `docs/source/reference/objectives_offline.rst`",
            "",
            "Benchmark against DiscreteCQL (pebc_torchrl's `benchmarks/loss_throughput.py`, one CPU thread, "
            f"K = {pebc['num_actions']}, batch {pebc['batch_size']}, updates/s, eager):",
            "",
            "| loss | updates/s | ratio to PEBCLoss |",
            "|---|---|---|",
            *speed_lines,
            "",
            f"Closed loop (pebc_torchrl's toy driving world, `{study['command']}`, seeds {study['seeds']}; SRC = "
            "RC_gen (1 - CR_safe), the paper's summary):",
            "",
            "| row | SRC | RC_gen | CR_safe |",
            "|---|---|---|---|",
            *study_lines,
            "",
            "## Checklist",
            "",
            "- [ ] I have read the [CONTRIBUTION](CONTRIBUTING.md) guide (**required**)",
            "- [x] My change requires a change to the documentation.",
            "- [x] I have updated the tests accordingly (*required for a bug fix or a new feature*).",
            "- [x] I have updated the documentation accordingly.",
            "",
        ]
    )


def run_tests(checkout: Path, pytest_args: list[str]) -> int:
    """Runs the checkout's ``test/objectives/test_pebc.py`` on a copy of the installed torchrl with the module added;
    returns pytest's exit status."""
    spec = importlib.util.find_spec("torchrl")
    if spec is None or spec.origin is None:
        raise PullRequestError("torchrl is not installed here")
    installed = Path(spec.origin).parent
    with tempfile.TemporaryDirectory(prefix="torchrl_pr_") as tmp:
        overlay = Path(tmp) / "torchrl"
        shutil.copytree(installed, overlay, ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copyfile(checkout / "torchrl" / "objectives" / "pebc.py", overlay / "objectives" / "pebc.py")
        add_exports(overlay / "objectives" / "__init__.py")
        tests = checkout / "test" / "objectives"
        ini = Path(tmp) / "pytest.ini"
        ini.write_text("[pytest]\naddopts = -ra --tb=short\n")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([tmp, str(tests)])}
        command = [
            sys.executable,
            "-m",
            "pytest",
            "-c",
            str(ini),
            "--rootdir",
            str(tests),
            "--confcutdir",
            str(tests),
            "-p",
            "no:cacheprovider",
            "--doctest-modules",
            str(overlay / "objectives" / "pebc.py"),
            str(tests / "test_pebc.py"),
            *pytest_args,
        ]
        print("$", " ".join(command), flush=True)
        return subprocess.run(command, env=env, cwd=tmp).returncode


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("checkout", type=Path, help="a pytorch/rl working tree")
    parser.add_argument("--test", action="store_true", help="run the pull request's tests on the installed torchrl")
    parser.add_argument("--patch", type=Path, help="also write the change as a patch (git diff) to this file")
    parser.add_argument("--description", type=Path, help="also write the pull request's description to this file")
    argv = sys.argv[1:] if argv is None else argv
    pytest_args = argv[argv.index("--") + 1 :] if "--" in argv else []  # after --: pytest's own
    args = parser.parse_args(argv[: len(argv) - len(pytest_args) - bool(pytest_args or "--" in argv)])
    try:
        written = write_pull_request(args.checkout)
        for path in written:
            print(f"wrote {path}")
        findings = check_hooks(args.checkout, [written[0], written[-1]])
        if findings:
            raise PullRequestError("TorchRL's pre-commit hooks refuse the new files:\n" + "\n".join(findings))
        print("TorchRL's ufmt, flake8 and pydocstyle hooks pass on the new files")
        if args.description:
            description = pull_request_description()
            args.description.write_text(description)
            print(f"wrote {args.description}")
        if args.patch:
            subprocess.run(["git", "-C", str(args.checkout), "add", "-N", *map(str, written)], check=True)
            diff = subprocess.run(
                ["git", "-C", str(args.checkout), "diff", "--", *map(str, written)],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            tmp = args.patch.with_name(args.patch.name + ".tmp")
            tmp.write_text(diff)
            os.replace(tmp, args.patch)
            print(
                f"wrote {args.patch} ({len(diff.splitlines())} lines; git apply {args.patch} in a pytorch/rl checkout)"
            )
        return run_tests(args.checkout, pytest_args) if args.test else 0
    except PullRequestError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
