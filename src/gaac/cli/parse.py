"""Every command's flags parsed by tyro, with tyro's refusals made one line like gaac's own:
a value tyro cannot read (a 5,000-digit integer, a word for a number, an unknown flag) is a
:class:`ConfigError` naming it, not a framed box of many lines."""

from __future__ import annotations

import contextlib
import io
import re
from collections.abc import Sequence
from typing import Any

import tyro

from gaac.errors import ConfigError

_FRAME = re.compile(r"[│╭╮╰╯┃┏┓┗┛]")


def tyro_message(text: str) -> str:
    """The first section of tyro's framed error (its title and what follows, up to the first
    rule), as one line."""
    lines = [_FRAME.sub(" ", ln).strip() for ln in text.splitlines()]
    title, body = "", []
    for line in lines:
        if "─" in line or "━" in line:
            rule = re.sub(r"[─━]+", " ", line).strip()
            if not title and rule:
                title = rule
                continue
            if body:
                break
            continue
        if line:
            body.append(line)
    message = " ".join(" ".join(body).split())
    if title and message and not message.startswith(title):
        return f"{title}: {message}"
    return message or title or "bad arguments"


def parse(cls: type, argv: Sequence[str], **kwargs: Any) -> Any:
    """``tyro.cli(cls, args=argv, **kwargs)``; a refusal raises :class:`ConfigError` (one
    line), ``--help`` exits 0 as tyro does."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return tyro.cli(cls, args=list(argv), **kwargs)
    except SystemExit as exc:
        if exc.code in (0, None):
            raise
        raise ConfigError(tyro_message(err.getvalue())) from None
