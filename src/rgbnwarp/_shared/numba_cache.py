"""Where Numba keeps the compiled kernels: a writable folder, or a note why there is none.

Numba's ``cache=True`` stores compiled code beside the source (``__pycache__``)
or, when that is read-only, in a per-user folder under ``$HOME``. With neither
writable (a read-only install run by a user without a home, ``HOME=/nonexistent``)
every kernel fails to compile with "no locator available". :func:`ensure` is
called before the kernels are defined; it leaves a working setup alone and
otherwise points ``NUMBA_CACHE_DIR`` at a private folder in the temporary
directory, recording a one-line :data:`NOTE` that the command line prints.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path
from . import compiling as _compiling

NOTE = None
"""Why the cache folder was moved (None when it was not)."""


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
        return True
    except OSError:
        return False


def _user_cache(environ) -> Path:
    # what numba's user-wide locator uses: $XDG_CACHE_HOME or ~/.cache, then "numba"
    home = environ.get("HOME") or os.path.expanduser("~")
    base = environ.get("XDG_CACHE_HOME") or os.path.join(home, ".cache")
    return Path(base) / "numba"


def choose(package_dir, environ=None):
    """(cache folder to set or None, note or None) for kernels living in ``package_dir``."""
    environ = os.environ if environ is None else environ
    given = environ.get("NUMBA_CACHE_DIR")
    if given:
        if _writable(Path(given)):
            return None, None
        reason = f"NUMBA_CACHE_DIR={given} is not writable"
    elif _writable(Path(package_dir) / "__pycache__") or _writable(_user_cache(environ)):
        return None, None
    else:
        reason = f"neither {Path(package_dir) / '__pycache__'} nor {_user_cache(environ)} is writable"
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    fallback = Path(tempfile.gettempdir()) / f"rgbnwarp-numba-cache-{uid}"
    if _writable(fallback):
        try:
            os.chmod(fallback, 0o700)
        except OSError:
            pass
        return str(fallback), (f"{reason}; compiled kernels are cached in {fallback} instead "
                               "(set NUMBA_CACHE_DIR to choose the folder)")
    return None, f"{reason}, nor is {fallback}; the kernels may fail to compile (set NUMBA_CACHE_DIR)"


_DONE = False


def ensure(package_dir) -> None:
    """Apply :func:`choose` to this process (environment and, if loaded, Numba's config), then
    install the compile note (:func:`rgbnwarp._shared.compiling.install_note`); once."""
    global NOTE, _DONE
    if _DONE:
        return
    _DONE = True
    folder, NOTE = choose(package_dir)
    if folder is not None:
        os.environ["NUMBA_CACHE_DIR"] = folder
        config = sys.modules.get("numba.core.config")
        if config is not None:
            config.CACHE_DIR = folder

    _compiling.install_note()  # imports numba, so after the folder is chosen
