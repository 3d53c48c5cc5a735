"""JSON text from users, parsed without tracebacks.

``json.loads`` lets three kinds of hostile text escape as exceptions other than
``JSONDecodeError``: integers longer than Python's 4300-digit conversion limit
(``ValueError``), brackets nested deeper than the interpreter's recursion limit
(``RecursionError``), and integers too large for a float, which fail later when
converted (``OverflowError``). :func:`loads` turns integers of more than 30
digits into floats (so they read as infinite or huge and are refused by the
ordinary range checks) and reports the other two as :class:`JSONTextError`.
"""

from __future__ import annotations

import json

__all__ = ["JSONTextError", "loads"]

_MAX_INT_DIGITS = 30


class JSONTextError(ValueError):
    """The text is not JSON this package can read; ``str()`` says why in a few words."""


def _parse_int(text: str):
    digits = len(text) - (text[0] == "-")
    return float(text) if digits > _MAX_INT_DIGITS else int(text)


def loads(text):
    """Parse JSON text; integers over 30 digits become floats.

    Raises
    ------
    JSONTextError
        With a message such as ``not valid JSON (Expecting value at line 1,
        column 5)`` or ``nested too deeply``.
    """
    try:
        return json.loads(text, parse_int=_parse_int)
    except json.JSONDecodeError as exc:
        raise JSONTextError(f"not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except RecursionError:
        raise JSONTextError("not readable JSON: nested too deeply (brackets inside brackets "
                            "more than about a thousand levels)") from None
    except (ValueError, TypeError) as exc:
        raise JSONTextError(f"not valid JSON ({' '.join(str(exc).split())[:120]})") from None
