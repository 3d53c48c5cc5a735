"""Atomic file output: write to a temporary name beside the target, then rename.

A failure halfway (an exception, a full disk, Ctrl-C) leaves no half-written
file under the final name, and an existing file at that name stays as it was.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "check_output_folder",
           "publish_files"]


@contextlib.contextmanager
def atomic_path(path, suffix=None):
    """Yield a temporary path in the target's folder; rename it to ``path`` on success.

    Parameters
    ----------
    path : str or Path
        Final destination.
    suffix : str, optional
        Suffix of the temporary file (defaults to the destination's, so that
        writers which choose a format by extension, such as OpenCV, still work).
    """
    from .errors import InputError

    path = Path(path)
    if not path.name or path.is_dir():
        raise InputError(f"{path}: is a folder, not a file name; give the file to write")
    folder = path.parent if str(path.parent) else Path(".")
    suffix = path.suffix if suffix is None else suffix
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".part" + suffix, dir=folder)
    except OSError as exc:
        raise InputError(f"{path}: cannot write into the folder {folder} "
                         f"({exc.strerror or exc}); choose another output path") from None
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        # mkstemp makes the file private (0600); give the result the mode an
        # ordinary open() would have given it, so outputs are readable as usual.
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def umask() -> int:
    """The process's file-creation mask (read without changing it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _describe(path: Path) -> str:
    return "a folder" if path.is_dir() and not path.is_symlink() else "a file"


def _lead(label):
    """What goes before the folder in a message: ``out=`` (a parameter, ``out=results``; the CLI
    shows ``--out results``) or a label and a space (``frame folder results``)."""
    return label if label.endswith("=") else label + " "


def check_output_folder(out, owned, *, protect=(), label="out="):
    """Refuse an output folder whose replacement would lose something.

    Parameters
    ----------
    out : Path
        The output folder (may not exist yet).
    owned : set of str
        File names the writer may replace (its outputs); any other file in
        ``out`` is somebody else's and makes the folder unusable (sub-folders
        not named in ``owned`` are left alone).
    protect : sequence of paths
        Inputs of the run: none of them may be a file of ``out`` that would be
        replaced or removed (hard links included: compared by inode).
    label : str
        How the folder is named in messages (a parameter or option name).

    Raises
    ------
    InputError
    """
    from .errors import InputError

    head = _lead(label)
    if not str(out).strip():
        raise InputError(f"{head}'': give the name of the output folder")
    out = Path(out)
    if not out.exists():
        return
    if not out.is_dir():
        raise InputError(f"{head}{out}: exists and is not a folder; choose a folder name")
    protected = []
    for item in protect:
        if item is None:
            continue
        try:
            protected.append((Path(item), os.stat(item)))
        except OSError:
            continue
    try:
        entries = sorted(os.scandir(out), key=lambda e: e.name)
    except OSError as exc:
        raise InputError(f"{head}{out}: cannot list the folder ({exc.strerror})") from None
    # sub-folders that are not outputs are left alone (a later run's folder, 'again/'), but
    # any other file would be lost or stale beside this run's report
    foreign = [e for e in entries if (e.name in owned and not e.is_file(follow_symlinks=False))
               or (e.name not in owned and not e.is_dir(follow_symlinks=False))]
    if foreign:
        shown = ", ".join(f"{e.name} ({_describe(Path(e.path))})" for e in foreign[:3])
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        raise InputError(f"{head}{out}: holds {shown}{more}, which this command did not write; "
                         "an output folder holds one run's outputs only (it is replaced whole), "
                         "so choose a new or empty folder")
    for e in entries:
        st = e.stat(follow_symlinks=False)
        for item, ist in protected:
            if (st.st_dev, st.st_ino) == (ist.st_dev, ist.st_ino):
                raise InputError(f"{head}{out}: its {e.name} is an input of this command ({item}) "
                                 "and would be replaced; write to another folder")


def _run_jobs(stage, write_jobs, threads):
    """Run every write job into ``stage``; with ``threads`` > 1 several at once (OpenCV's
    encoders release the GIL). The first job's error, in the jobs' order, is raised after
    every job has finished, so nothing is still writing when the stage is removed."""
    if threads <= 1 or len(write_jobs) <= 1:
        for name, fn in write_jobs.items():
            fn(stage / name)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(threads, len(write_jobs))) as pool:
        futures = [pool.submit(fn, stage / name) for name, fn in write_jobs.items()]
    for f in futures:
        exc = f.exception()
        if exc is not None:
            raise exc


def publish_files(out, write_jobs, owned, *, protect=(), label="out=", threads=1):
    """Write files into a folder so that it ends up holding exactly this run's files, or is unchanged.

    Every file is first written into a hidden staging folder inside ``out``;
    only when all of them succeeded are the folder's earlier outputs moved
    aside and the new files moved in (a failure in that last step moves the
    earlier files back). Files of ``out`` that are not in ``owned`` make the
    call fail before anything is written (see :func:`check_output_folder`).

    Parameters
    ----------
    out : str or Path
    write_jobs : dict
        ``{file name: callable(path)}``; each callable writes one file at ``path``.
    owned : set of str
        Names this kind of run may leave in ``out`` (a superset of ``write_jobs``).
    protect, label : see :func:`check_output_folder`.
    threads : int
        Files written at the same time (the jobs must be independent).

    Returns
    -------
    dict
        ``{name: Path}`` of every file written.
    """
    import shutil

    from .errors import InputError, RGBNWarpError

    head = _lead(label)

    check_output_folder(out, set(owned) | set(write_jobs), protect=protect, label=label)
    out = Path(out)
    owned = set(owned) | set(write_jobs)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".rgbnwarp.", suffix=".part", dir=out))
    except OSError as exc:
        raise InputError(f"{head}{out}: cannot create the output folder ({exc.strerror})") from None
    old = stage.with_suffix(".old")
    moved_old, moved_new = [], []
    ok = False
    try:
        try:
            _run_jobs(stage, write_jobs, int(threads))
        except RGBNWarpError as exc:
            # the staging folder is an implementation detail: name the output instead
            text = str(exc).replace(str(stage), str(out))
            if isinstance(exc, InputError):
                raise type(exc)(text) from None
            raise
        except OSError as exc:
            raise InputError(f"{head}{out}: cannot write the outputs ({exc.strerror or exc}); "
                             "nothing was changed there") from None
        try:
            old.mkdir()
            for entry in os.scandir(out):
                if entry.name in owned and entry.is_file(follow_symlinks=False):
                    os.replace(entry.path, old / entry.name)
                    moved_old.append(entry.name)
            for name in write_jobs:
                os.replace(stage / name, out / name)
                moved_new.append(name)
        except OSError as exc:
            for name in moved_new:
                with contextlib.suppress(OSError):
                    os.unlink(out / name)
            for name in moved_old:
                with contextlib.suppress(OSError):
                    os.replace(old / name, out / name)
            raise InputError(f"{head}{out}: cannot move the outputs in ({exc.strerror or exc}); "
                             "the folder was left as it was") from None
        ok = True
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if ok or not moved_old:
            shutil.rmtree(old, ignore_errors=True)
        if created and not ok:
            with contextlib.suppress(OSError):
                out.rmdir()
    return {name: out / name for name in write_jobs}
