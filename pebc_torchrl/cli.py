"""Typed command lines: dataclass configs parsed by tyro, checked against their documented ranges.

A config is a dataclass whose fields carry a docstring (shown by ``--help``) and, where a value has
a range, ``bounded(...)`` metadata. :func:`parse` builds the command line with tyro (booleans as
``--flag/--no-flag``, choices from ``Literal`` types), then :func:`validate` checks every numeric
field (finite, within its bounds) and every ``choices`` field. A bad value ends the program with a
one-line ``error: ...`` naming the flag and the accepted range, exit status 2, before anything is
created on disk.

Examples:
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Demo:
    ...     steps: int = bounded(10, ge=1)
    ...     '''gradient updates'''
    ...     lr: float = bounded(3e-4, gt=0)
    ...     '''learning rate'''
    >>> parse(Demo, ["--steps", "5"])
    Demo(steps=5, lr=0.0003)
    >>> validate(Demo(steps=0))
    ['--steps must be >= 1, got 0']
    >>> validate(Demo(lr=float("nan")))
    ['--lr must be a finite number > 0, got nan']
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import sys
from typing import Callable, Sequence, TypeVar

import tyro

__all__ = ["ConfigError", "bounded", "choice_field", "fail", "flag", "parse", "validate"]

T = TypeVar("T")


class ConfigError(ValueError):
    """A config value outside its documented range (the message names the flag)."""


def bounded(default, *, ge=None, gt=None, le=None, lt=None, finite: bool = True):
    """A dataclass field whose value must satisfy the given bounds (and be finite, for floats)."""
    return dataclasses.field(default=default, metadata={"bounds": (ge, gt, le, lt), "finite": finite})


def choice_field(default: str, choices: Callable[[], Sequence[str]]):
    """A string field whose accepted values are ``choices()`` (evaluated when validating, e.g. a registry)."""
    return dataclasses.field(default=default, metadata={"choices": choices})


def flag(name: str) -> str:
    """The command-line flag of a field: ``batch_size`` -> ``--batch-size``."""
    return "--" + name.replace("_", "-")


def _describe(ge, gt, le, lt) -> str:
    parts = [f"{op} {v:g}" if isinstance(v, float) else f"{op} {v}"
             for op, v in ((">=", ge), (">", gt), ("<=", le), ("<", lt)) if v is not None]
    return " and ".join(parts)


def validate(cfg) -> list[str]:
    """Messages for every field of ``cfg`` outside its bounds or choices (empty when all are valid)."""
    errors = []
    for field in dataclasses.fields(cfg):
        value = getattr(cfg, field.name)
        choices = field.metadata.get("choices")
        if choices is not None and value not in choices():
            errors.append(f"{flag(field.name)} must be one of {', '.join(choices())}; got {value!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        bounds = field.metadata.get("bounds", (None, None, None, None))
        finite = field.metadata.get("finite", True)
        ge, gt, le, lt = bounds
        bad_number = finite and isinstance(value, float) and not math.isfinite(value)
        out_of_range = not bad_number and ((ge is not None and not value >= ge) or (gt is not None and not value > gt)
                                           or (le is not None and not value <= le)
                                           or (lt is not None and not value < lt))
        if bad_number or out_of_range:
            rng = _describe(*bounds)
            what = "a finite number" + (f" {rng}" if rng else "") if isinstance(value, float) and finite else rng
            errors.append(f"{flag(field.name)} must be {what}, got {value!r}")
    return errors


_BOX_CHARS = "│╭╮╰╯─┤├-— \t"


def _one_line(text: str) -> str:
    """The message of tyro's boxed error output (title, rule, message, ...) as one line."""
    lines = [line.strip(_BOX_CHARS) for line in text.splitlines()]
    lines = [line for line in lines if line]
    body = [line for line in lines[1:] if not line.startswith(("For full helptext", "Argument helptext"))]
    message = body[0] if body else lines[0] if lines else text.strip()
    if message.startswith("Unrecognized options"):
        message += " (booleans are --flag / --no-flag; see --help)"
    return message


def fail(message: str, status: int = 2) -> None:
    """Ends the program with a one-line error (exit 2: a bad flag; 1: a bad file)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(status)


def parse(config_type: type[T], argv: Sequence[str] | None = None, *, default: T | None = None,
          description: str | None = None, prog: str | None = None) -> T:
    """Parses ``argv`` into ``config_type`` (starting from ``default``) and validates it.

    ``--help`` prints every flag with its docstring and exits 0; a bad or out-of-range value
    exits 2 with one line on stderr.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if "-h" in args or "--help" in args:
        return tyro.cli(config_type, args=args, default=default, description=description, prog=prog)
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(stderr):
            cfg = tyro.cli(config_type, args=args, default=default, description=description, prog=prog)
    except SystemExit as exit_:
        if exit_.code:
            fail(_one_line(stderr.getvalue()), 2)
        raise
    errors = validate(cfg)
    if errors:
        fail("; ".join(errors), 2)
    return cfg
