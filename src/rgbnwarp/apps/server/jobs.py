"""The editor's long computations (Apply): run in a thread, with progress, cancellable.

A :class:`Job` runs one function in a thread of its own and keeps what the page
polls: its state, the pipeline's current stage (the ``progress=`` callback of
:func:`rgbnwarp.warp.warp`), an estimate of the fraction done, and at the end
the answer or the error. :meth:`Job.cancel` asks it to stop: the next progress
call raises :class:`Cancelled`, so the pipeline stops at the start of its next
stage (a compiled kernel that runs is not interrupted) and nothing is kept; a
cancel that comes after the last stage started is too late, and the job ends
as done.

The fraction is the share of the pipeline's stages started: one step's stages in
order (:data:`STEP_STAGES`), step ``k`` of ``n`` as ``(k - 1 + i / len) / n``. It
counts stages, not seconds.
"""

from __future__ import annotations

import re
import secrets
import threading
import time
from collections import OrderedDict

__all__ = ["Job", "JobTable", "Cancelled", "STEP_STAGES", "stage_fraction"]

#: The pipeline's stages of one step, in the order it runs them (rgbnwarp.warp).
STEP_STAGES = ("constraints", "fit", "field", "residue", "field+deform", "deform", "relight",
               "compose", "fill")
_STEP = re.compile(r"\bstep (\d+)/(\d+)\b")
_KEEP_JOBS = 8


class Cancelled(Exception):
    """Raised inside a job's computation when the page cancelled it."""


def stage_fraction(text, last=0.0):
    """The fraction of a warp done when the pipeline reports ``text`` (never below ``last``).

    ``text`` is what :func:`rgbnwarp.warp.warp` passes its ``progress``
    callback: ``"STAGE: DETAIL"``, the detail of a step's stage starting with
    ``"step K/N"``.
    """
    stage = text.split(":", 1)[0].strip()
    m = _STEP.search(text)
    if m and stage in STEP_STAGES:
        k, n = int(m.group(1)), max(1, int(m.group(2)))
        frac = (k - 1 + STEP_STAGES.index(stage) / len(STEP_STAGES)) / n
    elif stage == "relight" and not m:
        frac = 0.97  # global mode: the whole picture relit after the steps
    else:
        frac = 0.0  # the light and residue before the first step
    return max(float(last), min(0.99, frac))


class Job:
    """One computation running in a thread (see the module's notes).

    Parameters
    ----------
    run : callable
        ``run(progress)`` computes and returns the answer (a JSON-ready dict);
        ``progress(text)`` is to be passed on to the pipeline.
    describe_error : callable
        ``describe_error(exc)`` -> ``(status, message, problems)`` for an exception
        ``run`` raised (the server's words for it).
    """

    def __init__(self, run, describe_error):
        self.id = secrets.token_hex(8)
        self.state = "running"          # running, done, failed, cancelled
        self.stage = "starting"
        self.fraction = 0.0
        self.started = time.monotonic()
        self.ended = None
        self.answer = None
        self.error = None               # {"status", "error", "problems"}
        self._cancel = threading.Event()
        self._run, self._describe = run, describe_error
        self._thread = threading.Thread(target=self._main, name=f"rgbnwarp-job-{self.id}", daemon=True)

    def start(self):
        self._thread.start()
        return self

    def _progress(self, text):
        if self._cancel.is_set():
            raise Cancelled()
        self.stage = " ".join(str(text).split())[:200]
        self.fraction = stage_fraction(self.stage, self.fraction)

    def _main(self):
        try:
            # a cancel that comes after the last stage started is too late: the result is
            # kept (the session stored it) and shown
            self.answer = self._run(self._progress)
            self.fraction, self.state = 1.0, "done"
        except Cancelled:
            self.state = "cancelled"
        except Exception as exc:  # noqa: BLE001 - reported to the page, as the server reports it
            status, message, problems = self._describe(exc)
            self.error = {"status": status, "error": message, "problems": list(problems)}
            self.state = "failed"
        finally:
            self.ended = time.monotonic()

    def cancel(self):
        """Ask the job to stop (at the start of the pipeline's next stage)."""
        if self.state == "running":
            self._cancel.set()

    def wait(self, timeout=None):
        self._thread.join(timeout)
        return self.state != "running"

    def status(self, with_answer=True):
        """What the page polls: ``{id, state, stage, fraction, seconds, cancelling}``, plus
        ``answer`` once done (``with_answer``) or ``status``/``error``/``problems`` when it failed."""
        end = self.ended if self.ended is not None else time.monotonic()
        out = {"id": self.id, "state": self.state, "stage": self.stage,
               "fraction": round(self.fraction, 4), "seconds": round(end - self.started, 3),
               "cancelling": self._cancel.is_set() and self.state == "running"}
        if self.state == "done" and with_answer:
            out["answer"] = self.answer
        if self.state == "failed":
            out.update(self.error)
        return out


class JobTable:
    """The session's recent jobs, by id (the oldest finished ones are forgotten)."""

    def __init__(self):
        self._jobs = OrderedDict()
        self._lock = threading.Lock()

    def start(self, run, describe_error):
        job = Job(run, describe_error)
        with self._lock:
            self._jobs[job.id] = job
            while len(self._jobs) > _KEEP_JOBS:
                old = next((k for k, j in self._jobs.items() if j.state != "running"), None)
                if old is None:
                    break
                del self._jobs[old]
        return job.start()

    def get(self, job_id):
        with self._lock:
            return self._jobs.get(str(job_id))

    def running(self):
        with self._lock:
            return [j for j in self._jobs.values() if j.state == "running"]
