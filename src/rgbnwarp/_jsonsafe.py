"""JSON in and out: text from users parsed without tracebacks, and values made JSON-ready.

``json.loads`` lets three kinds of hostile text escape as exceptions other than
``JSONDecodeError``: integers longer than Python's 4300-digit conversion limit
(``ValueError``), brackets nested deeper than the interpreter's recursion limit
(``RecursionError``), and integers too large for a float, which fail later when
converted (``OverflowError``). :func:`loads` turns integers of more than 30
digits into floats (so they read as infinite or huge and are refused by the
ordinary range checks) and reports the other two as :class:`JSONTextError`.
It also refuses an object that names one key twice: ``json.loads`` keeps the
last value and drops the others without a word, so a sketch, lighting file or
manifest edited by hand would silently lose what the user wrote first.

:func:`jsonable` is the one conversion of reports and diagnostics (NumPy scalars and arrays,
dataclasses, records with ``to_dict``) to plain JSON types.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

__all__ = ["JSONTextError", "loads", "jsonable"]


def jsonable(value, *, max_array=None, nonfinite="string"):
    """``value`` with every part a plain JSON type.

    Parameters
    ----------
    value : object
        Dicts, lists, tuples, NumPy arrays and scalars, dataclasses, objects with
        ``to_dict()``; anything else becomes its ``str``.
    max_array : int, optional
        Arrays with more elements become ``{"shape", "max_abs"}`` (reports stay small).
    nonfinite : {"string", "null"}
        Non-finite floats as ``"inf"``/``"nan"`` strings, or as ``None``.
    """
    def conv(v):
        if v is None or isinstance(v, str):
            return v
        if isinstance(v, (bool, np.bool_)):
            return bool(v)
        if isinstance(v, (int, np.integer)):
            return int(v)
        if isinstance(v, (float, np.floating)):
            f = float(v)
            return f if math.isfinite(f) else (str(f) if nonfinite == "string" else None)
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, np.ndarray):
            if max_array is not None and v.size > max_array:
                return {"shape": list(v.shape),
                        "max_abs": float(np.max(np.abs(v))) if v.size else 0.0}
            return conv(v.tolist())
        if hasattr(v, "to_dict") and not isinstance(v, type):
            return conv(v.to_dict())
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {k: conv(x) for k, x in dataclasses.asdict(v).items()}
        return str(v)

    return conv(value)

_MAX_INT_DIGITS = 30


class JSONTextError(ValueError):
    """The text is not JSON this package can read; ``str()`` says why in a few words."""


def _parse_int(text: str):
    digits = len(text) - (text[0] == "-")
    return float(text) if digits > _MAX_INT_DIGITS else int(text)


class _DuplicateKey(Exception):
    def __init__(self, key):
        super().__init__(key)
        self.key = key


def _unique_keys(pairs):
    """``object_pairs_hook``: a dict of ``pairs``, refusing a key given twice."""
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen = set()
        for key, _ in pairs:
            if key in seen:
                raise _DuplicateKey(key)
            seen.add(key)
    return obj


def loads(text):
    """Parse JSON text; integers over 30 digits become floats; a key given twice in one
    object is refused.

    Raises
    ------
    JSONTextError
        With a message such as ``not valid JSON (Expecting value at line 1,
        column 5)``, ``nested too deeply`` or ``the key 'steps' appears twice in
        one object``.
    """
    try:
        return json.loads(text, parse_int=_parse_int, object_pairs_hook=_unique_keys)
    except _DuplicateKey as exc:
        key = exc.key if len(exc.key) <= 60 else exc.key[:57] + "..."
        raise JSONTextError(f"the key {key!r} appears twice in one object (JSON would keep only the "
                            "last value); remove one of them") from None
    except json.JSONDecodeError as exc:
        raise JSONTextError(f"not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except RecursionError:
        raise JSONTextError("not readable JSON: nested too deeply (brackets inside brackets "
                            "more than about a thousand levels)") from None
    except (ValueError, TypeError) as exc:
        raise JSONTextError(f"not valid JSON ({' '.join(str(exc).split())[:120]})") from None
