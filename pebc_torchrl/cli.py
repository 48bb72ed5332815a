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
import functools
import io
import math
import sys
from collections.abc import Callable, Sequence
from typing import TypeVar

import tyro

__all__ = ["ConfigError", "bounded", "choice_field", "fail", "flag", "option_names", "parse", "validate"]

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
    parts = [
        f"{op} {v:g}" if isinstance(v, float) else f"{op} {v}"
        for op, v in ((">=", ge), (">", gt), ("<=", le), ("<", lt))
        if v is not None
    ]
    return " and ".join(parts)


@functools.cache
def option_names(config_type: type) -> dict[str, str]:
    """{field name: the option's name on the command line, with underscores} of a config dataclass: the field's own
    name, or the ``name`` of its ``tyro.conf.arg`` marker."""
    import typing

    hints = typing.get_type_hints(config_type, include_extras=True)
    return {
        f.name: next((m.name for m in getattr(hints[f.name], "__metadata__", ()) if getattr(m, "name", None)), f.name)
        for f in dataclasses.fields(config_type)
    }


def validate(cfg) -> list[str]:
    """Messages for every field of ``cfg`` (and of its nested config groups) outside its bounds or choices (empty
    when all are valid)."""
    errors = []
    names = option_names(type(cfg))
    for field in dataclasses.fields(cfg):
        value = getattr(cfg, field.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            errors += validate(value)
            continue
        name = names[field.name]
        choices = field.metadata.get("choices")
        if choices is not None and value not in choices():
            named = ", ".join(c if c else '"" (the default)' for c in choices())
            errors.append(f"{flag(name)} must be one of {named}; got {value!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        bounds = field.metadata.get("bounds", (None, None, None, None))
        finite = field.metadata.get("finite", True)
        ge, gt, le, lt = bounds
        bad_number = finite and isinstance(value, float) and not math.isfinite(value)
        out_of_range = not bad_number and (
            (ge is not None and not value >= ge)
            or (gt is not None and not value > gt)
            or (le is not None and not value <= le)
            or (lt is not None and not value < lt)
        )
        if bad_number or out_of_range:
            rng = _describe(*bounds)
            what = "a finite number" + (f" {rng}" if rng else "") if isinstance(value, float) and finite else rng
            errors.append(f"{flag(name)} must be {what}, got {value!r}")
    return errors


class _Rejected(Exception):
    """tyro rejected the command line; ``message`` says why in one line."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


def _rejection(event) -> str:
    """One line for a tyro parse-failure event (tyro's ``_errors`` hook, its interception API since 1.0)."""
    from tyro import _errors as events

    def name(argument) -> str:
        return argument.display_name() if argument is not None else "the command line"

    if isinstance(event, events.UnrecognizedArgs):
        return f"unrecognized options: {' '.join(event.tokens)} (booleans are --flag / --no-flag; see --help)"
    if isinstance(event, events.InvalidChoice):
        return f"{name(event.argument)} must be one of {', '.join(map(str, event.choices))}; got {event.value!r}"
    if isinstance(event, events.BadValue):
        value = f" {event.offending_value!r}" if event.offending_value is not None else ""
        return (
            f"{name(event.argument)} cannot take the value{value} (see --help)"
            if value
            else f"{name(event.argument)} needs a value (see --help)"
        )
    if isinstance(event, events.MissingArgs):
        return "missing " + ", ".join(a.arg.display_name() for a in event.missing_arguments)
    if isinstance(event, events.InstantiationFailure):
        lines = [line.strip() for line in str(event.message).splitlines() if line.strip()]
        return f"{name(event.argument)}: {lines[0] if lines else 'invalid value'}"
    return f"the command line was rejected ({type(event).__name__}; see --help)"


def _raise_rejection(event) -> None:
    raise _Rejected(_rejection(event))


def fail(message: str, status: int = 2) -> None:
    """Ends the program with a one-line error (exit 2: a bad flag; 1: a bad file)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(status)


def parse(
    config_type: type[T],
    argv: Sequence[str] | None = None,
    *,
    default: T | None = None,
    description: str | None = None,
    prog: str | None = None,
) -> T:
    """Parses ``argv`` into ``config_type`` (starting from ``default``) and validates it.

    ``--help`` prints every flag with its docstring and exits 0; a bad or out-of-range value
    exits 2 with one line on stderr.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if "-h" in args or "--help" in args:
        return tyro.cli(config_type, args=args, default=default, description=description, prog=prog)
    from tyro import _errors

    try:
        with _errors.on_parse_error(_raise_rejection), contextlib.redirect_stdout(io.StringIO()):
            cfg = tyro.cli(config_type, args=args, default=default, description=description, prog=prog)
    except _Rejected as rejected:
        fail(rejected.message, 2)
    errors = validate(cfg)
    if errors:
        fail("; ".join(errors), 2)
    from pebc_torchrl.progress import plain_torchrl_logs

    plain_torchrl_logs()  # every command parses its flags here
    return cfg
