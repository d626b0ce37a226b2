"""Names that reach file names: checked, so that nothing is written outside the output folder."""

from __future__ import annotations

import re

from dspgd.errors import ConfigError

#: Allowed: a letter or digit, then letters, digits, ``.``, ``_``, ``-``; at most 100.
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def check_name(key: str, value: object) -> str:
    """``value`` if it is a safe file-name stem, else :class:`ConfigError` naming ``key``.

    Safe: 1-100 characters of ``A-Z a-z 0-9 . _ -``, starting with a letter or digit, no
    ``..``; so never empty, hidden, absolute, or holding a path separator or a NUL."""
    if not isinstance(value, str) or not SAFE_NAME.fullmatch(value) or ".." in value:
        shown = (
            repr(value)
            if not isinstance(value, str) or len(value) < 60
            else repr(value[:60]) + "..."
        )
        raise ConfigError(
            f"{key} = {shown}: must be a file-name stem of 1-100 characters A-Z a-z 0-9 . _ - "
            "starting with a letter or digit, without '..' (it names the output files)"
        )
    return value
