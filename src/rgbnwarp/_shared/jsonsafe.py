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
import os
import stat
from pathlib import Path
from ..errors import InputError

__all__ = ["JSONTextError", "loads", "jsonable", "read_text", "MAX_TEXT_BYTES"]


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


MAX_TEXT_BYTES = 64 << 20
"""Largest text file :func:`read_text` reads (a light file, manifest or curves file)."""


def read_text(path, what):
    """The UTF-8 text of a small regular file; one clear error for anything else (a folder,
    a FIFO, which would block, an enormous file, bytes that are not UTF-8)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}; check the path") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: is not a regular file; give the {what} itself")
    if st.st_size > MAX_TEXT_BYTES:
        raise InputError(f"{path}: is {st.st_size / 2**20:.0f} MB, far too large for a {what}")
    try:  # opened without blocking and checked again: a FIFO swapped in would block a read
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise InputError(f"{path}: is not a regular file; give the {what} itself")
            data = fh.read(MAX_TEXT_BYTES + 1)
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise InputError(f"{path}: line {line} is not UTF-8 text (byte 0x{data[exc.start]:02x}); "
                         f"save the {what} as UTF-8") from None
