"""Atomic output: files and folders that hold a whole result or the earlier one, never a mix.

- :func:`atomic_path` writes one file under a temporary name beside the target and renames
  it: a failure halfway (an exception, a full disk, Ctrl-C) leaves no half-written file
  under the final name, and an existing file at that name stays as it was.
- :func:`publish_files` writes a command's output folder all or nothing. The files are
  written into a staging folder beside the output folder, which then takes the output
  folder's place in **one** directory operation (Linux ``renameat2(RENAME_EXCHANGE)``; on
  other systems two renames, with the folder briefly absent): killed at any moment, the
  folder holds the earlier outputs or the new ones. The next run into the folder
  (:func:`recover`) completes or rolls back what an interrupted one left and removes its
  staging folders. Where the folder cannot be replaced (it is the current folder, a mount
  point, or its parent is not writable) the files are staged inside it and moved in one by
  one after a plan is written; an interrupted publish is then completed by the next run.
- :func:`output_lock` makes one run at a time write a given folder: a lock file beside the
  folder holds the owner's pid (an advisory ``flock`` that the kernel releases when its
  owner dies, so a stale lock never blocks); a second run is refused with the owner named.

Conventions: staging folders, plans and lock files are hidden entries whose names hold
``.rgbnwarp`` (``.OUT.1a2b3c4d.rgbnwarp-<id>.part`` beside ``OUT``; ``.rgbnwarp-<id>.part``
or ``.rgbnwarp.lock`` inside it). Sub-folders of an output folder that are not outputs
(``again/`` beside a demo's files) move into the new folder with it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import signal
import socket
import tempfile
import time
import uuid
import zlib
from pathlib import Path
import ctypes
from ..errors import InputError, RGBNWarpError

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "check_output_folder",
           "publish_files", "output_lock", "claim_output", "recover", "check_name"]

KILL_ENV = "RGBNWARP_TEST_KILL_AT"
"""Test hook: the name of a point of :func:`publish_files` where the process kills itself
(SIGKILL), to test that an interrupted publish leaves the old or the new folder."""


def _kill_point(name):
    if os.environ.get(KILL_ENV) == name:
        os.kill(os.getpid(), signal.SIGKILL)


def _strerror(exc):
    return getattr(exc, "strerror", None) or str(exc)


def check_name(path, head=""):
    """Refuse an output name the file system cannot hold (longer than its name or path limit).

    Parameters
    ----------
    path : str or Path
    head : str
        What goes before the path in the message (``"out="``: the parameter).

    Raises
    ------
    InputError
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    probe = folder
    while not os.path.exists(probe) and probe != probe.parent:
        probe = probe.parent
    try:
        name_max = os.pathconf(probe, "PC_NAME_MAX")
        path_max = os.pathconf(probe, "PC_PATH_MAX")
    except (OSError, ValueError):
        name_max, path_max = 255, 4096
    text = str(path)
    shown = text if len(text) <= 100 else f"{text[:60]}...{text[-30:]}"
    for part in path.parts:
        size = len(os.fsencode(part))
        if size > name_max:
            raise InputError(f"{head}{shown}: a name in it is {size} bytes long, over the file "
                             f"system's limit of {name_max} bytes; choose a shorter name")
    if len(os.fsencode(os.path.abspath(text))) >= path_max:
        raise InputError(f"{head}{shown}: the path is over the file system's limit of "
                         f"{path_max} bytes; choose a shorter one")


@contextlib.contextmanager
def atomic_path(path, suffix=None, *, error=None):
    """Yield a temporary path in the target's folder; rename it to ``path`` on success.

    Parameters
    ----------
    path : str or Path
        Final destination.
    suffix : str, optional
        Suffix of the temporary file (defaults to the destination's, so that
        writers which choose a format by extension, such as OpenCV, still work).
    error : callable, optional
        ``error(reason) -> message`` of the InputError raised when writing fails
        (default: ``"PATH: cannot write (REASON); nothing was written there"``).

    Raises
    ------
    InputError
        The folder cannot be written, the name is too long, or writing fails (a full
        disk): the message names ``path`` and the system's reason; nothing is left behind.
    """
    path = Path(path)
    check_name(path)
    if not path.name or os.path.isdir(path):
        raise InputError(f"{path}: is a folder, not a file name; give the file to write")
    folder = path.parent if str(path.parent) else Path(".")
    suffix = path.suffix if suffix is None else suffix
    created = _missing_ancestors(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        # a short temporary name: a final name near the limit still gets one
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem[:32]}.", suffix=".part" + suffix[:16],
                                   dir=folder)
    except OSError as exc:
        _remove_empty(created)
        raise InputError(f"{path}: cannot write into the folder {folder} "
                         f"({_strerror(exc)}); choose another output path") from None
    os.close(fd)
    tmp = Path(tmp)
    ok = False
    try:
        try:
            yield tmp
            # mkstemp makes the file private (0600); give the result the mode an
            # ordinary open() would have given it, so outputs are readable as usual.
            os.chmod(tmp, 0o666 & ~umask())
            os.replace(tmp, path)
        except OSError as exc:  # a full disk, a quota, a name the file system refuses
            reason = _strerror(exc)
            raise InputError(error(reason) if error else f"{path}: cannot write ({reason}); "
                             "nothing was written there") from None
        ok = True
    finally:
        with contextlib.suppress(OSError):
            if tmp.exists():
                tmp.unlink()
        if not ok:
            _remove_empty(created)


def check_writable(path, head=""):
    """Refuse, before any work, an output file that could not be written where it is named.

    Creates a file in its folder (and the folders :func:`atomic_path` would create) and
    removes them again: nothing is left behind either way.

    Parameters
    ----------
    path : str or Path
        The output file.
    head : str
        What goes before the path in the message (``"--layers "``).

    Raises
    ------
    InputError
    """
    path = Path(path)
    check_name(path, head)
    if not path.name or os.path.isdir(path):
        raise InputError(f"{head}{path}: is a folder, not a file name; give the file to write")
    folder = path.parent if str(path.parent) else Path(".")
    created = _missing_ancestors(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".rgbnwarp-probe.", dir=folder)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise InputError(f"{head}{path}: cannot write into the folder {folder} "
                         f"({_strerror(exc)}); choose another path") from None
    finally:
        _remove_empty(created)


def _missing_ancestors(folder: Path):
    """The folders ``folder.mkdir(parents=True)`` would create, deepest first."""
    out = []
    probe = Path(folder)
    while not os.path.lexists(probe) and probe != probe.parent:
        out.append(probe)
        probe = probe.parent
    return out


def _remove_empty(folders):
    for f in folders:
        with contextlib.suppress(OSError):
            f.rmdir()


def umask() -> int:
    """The process's file-creation mask (read without changing it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _describe(path: Path) -> str:
    return "a folder" if path.is_dir() and not path.is_symlink() else "a file"


def _lead(label):
    """What goes before the folder in a message: ``out=`` (a parameter, ``out=results``; the CLI
    shows ``--out results``) or a label and a space (``frame folder results``)."""
    return label if label.endswith("=") else label + " "


def _ours(name: str) -> bool:
    """Whether a folder entry is this module's own (staging folders, plans, locks)."""
    return name.startswith(".") and ".rgbnwarp" in name


def check_output_folder(out, owned, *, protect=(), label="out="):
    """Refuse an output folder whose replacement would lose something.

    Parameters
    ----------
    out : Path
        The output folder (may not exist yet).
    owned : set of str
        File names the writer may replace (its outputs); any other file in
        ``out`` is somebody else's and makes the folder unusable (sub-folders
        not named in ``owned`` are left alone, and move with the folder).
    protect : sequence of paths
        Inputs of the run: none of them may be a file of ``out`` that would be
        replaced or removed (hard links included: compared by inode).
    label : str
        How the folder is named in messages (a parameter or option name).

    Raises
    ------
    InputError
    """
    head = _lead(label)
    if not str(out).strip():
        raise InputError(f"{head}'': give the name of the output folder")
    out = Path(out)
    check_name(out, head)
    if not os.path.lexists(out):
        return
    if not out.is_dir():
        raise InputError(f"{head}{out}: exists and is not a folder; choose a folder name")
    protected = []
    for item in protect:
        if item is None:
            continue
        try:
            protected.append((Path(item), os.stat(item)))
        except (OSError, ValueError):
            continue
    try:
        entries = sorted((e for e in os.scandir(out) if not _ours(e.name)), key=lambda e: e.name)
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


# -- where a folder is published, and its lock ------------------------------------------------


def _target(out: Path) -> Path:
    """The absolute path of the folder itself (a symbolic link to a folder: its target)."""
    out = Path(os.path.abspath(out))
    if os.path.islink(out):
        return Path(os.path.realpath(out))
    parent = out.parent
    return Path(os.path.realpath(parent)) / out.name if parent.exists() else out


def _tag(target: Path) -> str:
    """Prefix of the hidden entries beside ``target`` (its name, shortened, and a checksum)."""
    name = target.name
    return f".{name[:64]}.{zlib.crc32(os.fsencode(name)):08x}.rgbnwarp"


def _in_place(target: Path) -> bool:
    """Whether the folder must be published file by file (see the module docstring)."""
    if not target.is_dir():
        return False
    if not os.access(target.parent, os.W_OK | os.X_OK):
        return True
    with contextlib.suppress(OSError):
        if os.path.samefile(target, os.getcwd()):
            return True  # replacing it would strand the shell that is in it
    return os.path.ismount(target)


def _lock_path(target: Path) -> Path:
    """Beside the folder (where it can be written), so that every run finds the same lock
    whatever its current folder; inside it where its parent is read-only."""
    if target.is_dir() and not os.access(target.parent, os.W_OK | os.X_OK):
        return target / ".rgbnwarp.lock"
    return target.parent / (_tag(target) + ".lock")


_HELD: dict = {}  # lock path -> [fd, depth, thread]: a thread re-entering its own lock


@contextlib.contextmanager
def output_lock(out, *, label="out="):
    """Hold the output lock of folder ``out`` (re-entrant within a process).

    Raises
    ------
    InputError
        Another process holds it (the message names its pid, host and start time).
    """
    try:
        import fcntl
    except ImportError:  # no flock on this system: the pid-file rule below
        fcntl = None

    head = _lead(label)
    target = _target(Path(out))
    created = _missing_ancestors(target.parent)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{head}{out}: cannot create the output folder ({_strerror(exc)})"
                         ) from None
    path = _lock_path(target)
    key = str(path)
    import threading

    me = threading.get_ident()
    if key in _HELD and _HELD[key][2] != me:
        raise InputError(f"{head}{out}: is being written by another thread of this process; "
                         "write one result to a folder at a time")
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield
        finally:
            _HELD[key][1] -= 1
        return
    fd = None
    for _ in range(20):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        except OSError as exc:
            _remove_empty(created)
            raise InputError(f"{head}{out}: cannot create its lock file {path} "
                             f"({_strerror(exc)}); check that the folder is writable") from None
        try:
            if fcntl is None:
                raise OSError(errno.ENOSYS, "no flock on this system")
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.read(fd, 200).decode("utf-8", "replace").split()
            os.close(fd)
            who = (f"pid {owner[0]} on {owner[1]}, started {owner[2].replace('T', ' ')}"
                   if len(owner) >= 3 else "its pid not yet written")
            raise InputError(f"{head}{out}: another rgbnwarp run ({who}) is writing this folder; "
                             "wait for it to finish, or choose another folder") from None
        except OSError as exc:  # a file system without locks: pid-file rule instead
            if os.fstat(fd).st_size == 0:  # only just created, by this open: not an owner's
                with contextlib.suppress(OSError):
                    os.unlink(path)
            os.close(fd)
            fd = _pid_lock(path, head, out, exc)
            break
        # the previous owner may have removed the file just before we locked it
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except OSError:
            same = False
        if same:
            break
        os.close(fd)
        fd = None
    if fd is None:
        raise InputError(f"{head}{out}: its lock file {path} keeps changing; another program "
                         "is using it")
    os.ftruncate(fd, 0)
    os.write(fd, (f"{os.getpid()} {socket.gethostname() or '?'} "
                  f"{time.strftime('%Y-%m-%dT%H:%M:%S')}\n").encode())
    _HELD[key] = [fd, 1, me]
    try:
        yield
    finally:
        del _HELD[key]
        with contextlib.suppress(OSError):
            os.unlink(path)
        os.close(fd)
        _remove_empty(created)  # folders made for a run that wrote nothing there


def _pid_lock(path, head, out, why):
    """Exclusive creation of the lock file holding our pid (where ``flock`` is unavailable);
    a lock whose pid is not running on this host is stale and taken over."""
    host = socket.gethostname() or "?"
    for _ in range(3):
        try:
            return os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0),
                           0o666)
        except FileExistsError:
            try:
                owner = Path(path).read_text(encoding="utf-8", errors="replace").split()
            except OSError:
                owner = []
            alive = True
            if len(owner) >= 2 and owner[1] == host and owner[0].isdigit():
                try:
                    os.kill(int(owner[0]), 0)
                except ProcessLookupError:
                    alive = False
                except PermissionError:
                    pass
            if alive:
                raise InputError(f"{head}{out}: another rgbnwarp run (pid "
                                 f"{owner[0] if owner else '?'}) is writing this folder; wait for "
                                 "it to finish, or choose another folder") from None
            with contextlib.suppress(OSError):
                os.unlink(path)  # stale: its owner is gone
        except OSError as exc:
            raise InputError(f"{head}{out}: cannot lock the folder ({_strerror(exc)}; "
                             f"{_strerror(why)})") from None
    raise InputError(f"{head}{out}: cannot take its lock file {path}")


@contextlib.contextmanager
def claim_output(out, owned, *, protect=(), label="out="):
    """Before a run's work: lock ``out``, recover what an interrupted run left there, and
    check that replacing it loses nothing (:func:`check_output_folder`). Hold it until
    the outputs are published."""
    check_output_folder(out, owned, protect=protect, label=label)  # before creating anything
    with output_lock(out, label=label):
        recover(out)
        check_output_folder(out, owned, protect=protect, label=label)
        yield


# -- recovery ---------------------------------------------------------------------------------


def recover(out):
    """Complete or roll back what an interrupted publish left for folder ``out``, and remove
    its staging folders. Call it holding the folder's lock.

    Returns
    -------
    list of str
        What was done, one phrase each (empty when nothing was left).
    """
    target = _target(Path(out))
    done = []
    parent = target.parent
    if parent.is_dir():
        tag = _tag(target)
        try:
            left = sorted(p for p in parent.iterdir() if p.name.startswith(tag + "-"))
        except OSError:
            left = []
        if left and not os.path.lexists(target):
            # killed between the two renames of a two-step swap: the new folder is whole
            for suffix in (".new", ".old"):
                pick = [p for p in left if p.suffix == suffix]
                if pick:
                    os.rename(pick[0], target)
                    left.remove(pick[0])
                    done.append(f"restored {target.name} from {'the new' if suffix == '.new' else 'the old'} "
                                "outputs of an interrupted run")
                    break
        for p in left:
            if target.is_dir() and p.is_dir() and not p.is_symlink():
                _carry_folders(p, target)
            _remove(p)
            done.append(f"removed {p.name}")
    if target.is_dir():
        done += _recover_inside(target)
    return done


def _recover_inside(target: Path):
    done = []
    try:
        inside = sorted(p for p in target.iterdir() if _ours(p.name) and p.is_dir())
    except OSError:
        return done
    for p in inside:
        if p.name.startswith(".rgbnwarp-") and p.suffix == ".ready":
            _finish_in_place(target, p)
            done.append(f"completed the interrupted publish {p.name}")
        elif p.name.startswith(".rgbnwarp.") and p.suffix == ".old":
            # an earlier version's publish, interrupted after moving the old outputs aside:
            # unless the new report arrived (it was moved in last), put the old ones back
            if not (target / "report.json").exists():
                for f in p.iterdir():
                    if f.is_file():
                        os.replace(f, target / f.name)
                done.append(f"restored the outputs {p.name} held")
            _remove(p)
        else:
            _remove(p)
            done.append(f"removed {p.name}")
    return done


def _remove(p: Path):
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            p.unlink()


def _carry_folders(src: Path, dst: Path):
    """Move the sub-folders of ``src`` (not outputs: somebody else's) into ``dst``."""
    for entry in os.scandir(src):
        if entry.is_dir(follow_symlinks=False) and not _ours(entry.name) \
                and not os.path.lexists(dst / entry.name):
            os.rename(entry.path, dst / entry.name)


# -- publishing -------------------------------------------------------------------------------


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


def _exchange(a: Path, b: Path) -> bool:
    """Swap two directory entries in one step (Linux ``renameat2`` with ``RENAME_EXCHANGE``);
    False where the system or the file system has no such operation."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(str(a)), at_fdcwd, os.fsencode(str(b)), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def publish_files(out, write_jobs, owned, *, protect=(), label="out=", threads=1):
    """Write files into a folder so that it ends up holding exactly this run's files, or is unchanged.

    Every file is first written into a staging folder; only when all of them succeeded
    does the staging folder take the output folder's place (see the module docstring:
    one directory operation, recovered by the next run if interrupted). Files of ``out``
    that are not in ``owned`` make the call fail before anything is written (see
    :func:`check_output_folder`); its sub-folders move into the new folder.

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
    owned = set(owned) | set(write_jobs)
    out = Path(out)
    check_name(out, _lead(label))
    for name in write_jobs:
        check_name(out / name)
    with claim_output(out, owned, protect=protect, label=label):
        target = _target(out)
        if _in_place(target):
            _publish_in_place(out, target, write_jobs, owned, threads, label)
        else:
            _publish_folder(out, target, write_jobs, threads, label)
    return {name: out / name for name in write_jobs}


def _job_errors(stage, out, head):
    """A context that turns a write job's failure into an error naming ``out``."""
    @contextlib.contextmanager
    def ctx():
        try:
            yield
        except RGBNWarpError as exc:
            # the staging folder is an implementation detail: name the output instead
            text = str(exc).replace(str(stage), str(out))
            if isinstance(exc, InputError):
                raise type(exc)(text) from None
            raise
        except OSError as exc:
            raise InputError(f"{head}{out}: cannot write the outputs ({_strerror(exc)}); "
                             "nothing was changed there") from None
    return ctx()


def _publish_folder(out, target: Path, write_jobs, threads, label):
    head = _lead(label)
    parent = target.parent
    ident = uuid.uuid4().hex[:12]
    stage = parent / f"{_tag(target)}-{ident}.part"
    created = _missing_ancestors(parent)
    try:
        parent.mkdir(parents=True, exist_ok=True)
        os.mkdir(stage)
        if target.is_dir():  # the new folder gets the old one's permissions
            os.chmod(stage, target.stat().st_mode & 0o7777)
    except OSError as exc:
        _remove_empty(created)
        raise InputError(f"{head}{out}: cannot create the output folder ({_strerror(exc)})"
                         ) from None
    published = False
    try:
        with _job_errors(stage, out, head):
            _run_jobs(stage, write_jobs, int(threads))
        _kill_point("staged")
        try:
            if not os.path.lexists(target):
                os.rename(stage, target)  # a new folder: one rename
                published = True
                return
            if _exchange(stage, target):
                published = True
                old = stage  # the staging name now holds the earlier outputs
                _kill_point("exchanged")
            else:
                new = stage.with_suffix(".new")
                os.rename(stage, new)
                _kill_point("renamed-new")
                old = parent / f"{_tag(target)}-{ident}.old"
                os.rename(target, old)
                _kill_point("renamed-old")
                os.rename(new, target)
                published = True
            _carry_folders(old, target)
            _kill_point("carried")
            _remove(old)
        except OSError as exc:
            if published:  # the outputs are in: what remains is the next run's to tidy
                return
            recover(out)
            raise InputError(f"{head}{out}: cannot move the outputs in ({_strerror(exc)}); the "
                             "folder was left as it was") from None
    finally:
        if not published:
            _remove(stage)
            _remove(stage.with_suffix(".new"))
            _remove_empty(created)


def _publish_in_place(out, target: Path, write_jobs, owned, threads, label):
    head = _lead(label)
    ident = uuid.uuid4().hex[:12]
    stage = target / f".rgbnwarp-{ident}.part"
    try:
        os.mkdir(stage)
    except OSError as exc:
        raise InputError(f"{head}{out}: cannot write into the folder ({_strerror(exc)})") from None
    ready = stage.with_suffix(".ready")
    try:
        with _job_errors(stage, out, head):
            _run_jobs(stage, write_jobs, int(threads))
            stale = sorted(e.name for e in os.scandir(target)
                           if e.name in owned and e.name not in write_jobs
                           and e.is_file(follow_symlinks=False))
            with open(stage / ".rgbnwarp-plan.json", "w", encoding="utf-8") as fh:
                json.dump({"write": list(write_jobs), "remove": stale}, fh)
        _kill_point("staged")
        os.rename(stage, ready)  # from here on the publish is completed, by this run or the next
    except BaseException:
        _remove(stage)
        raise
    _kill_point("ready")
    try:
        _finish_in_place(target, ready)
    except OSError as exc:
        raise InputError(f"{head}{out}: cannot move the outputs in ({_strerror(exc)}); the next "
                         "run into the folder completes it") from None


def _finish_in_place(target: Path, ready: Path):
    """Move a ready staging folder's files in, remove the stale outputs, remove it (idempotent:
    what an interrupted call did is not done again)."""
    try:
        plan = json.loads((ready / ".rgbnwarp-plan.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        plan = {"write": [], "remove": []}
    for k, name in enumerate(plan.get("write", [])):
        if (ready / name).exists():
            os.replace(ready / name, target / name)
        if k == 0:
            _kill_point("moved-first")
    for name in plan.get("remove", []):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(target / name)
    _remove(ready)
