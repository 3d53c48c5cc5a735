"""Open Ls that leave the ROI at a chosen angle (issue 25, "no folds at L's feet"), shared by
tests/constraints/test_feet.py and benchmarks/feet.py, and the pipeline's own measure of folds.

An L of the family starts on the ROI at P, leaves it at ``theta_p`` degrees from the ROI's
tangent toward the moving arc (turned out of the ROI for an outward bulge, into it for an
inward one), keeps that direction for ``lead`` of the step's size, swings through an apex
``depth`` of the ROI's radius out of (or into) the ROI, and comes back to Q the same way at
``theta_q``. 10 degrees is nearly along the ROI; 170 leans back over the fixed arc (an
overhang outward, a sliver beside the fixed arc inward).

Conventions: pixel (x, y) = (column, row), y down; ROIs run clockwise on screen.
"""

from __future__ import annotations

import math

import numpy as np

from rgbnwarp import constraints as cv
from rgbnwarp._shared.polyline import _crossings, self_intersections
from rgbnwarp.sketch import Step

#: ROI shapes of the family.
SHAPES = ("circle", "ellipse", "blob", "rounded square")


def roi_curve(kind, centre, radius, phase=0.0, n=160):
    """A closed ROI of ``kind`` (see :data:`SHAPES`) around ``centre``, clockwise on screen."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    if kind == "circle":
        pts = np.c_[np.cos(t), np.sin(t)]
    elif kind == "ellipse":
        pts = np.c_[1.35 * np.cos(t), 0.75 * np.sin(t)]
    elif kind == "blob":
        r = 1 + 0.12 * np.cos(3 * t + phase) + 0.05 * np.sin(5 * t + 2 * phase)
        pts = np.c_[np.cos(t), np.sin(t)] * r[:, None]
    elif kind == "rounded square":
        p = 6.0
        c, s = np.cos(t), np.sin(t)
        pts = np.c_[np.sign(c) * np.abs(c) ** (2 / p), np.sign(s) * np.abs(s) ** (2 / p)]
    else:
        raise ValueError(kind)
    return np.asarray(centre, float) + radius * pts


def _rot(v, a):
    ca, sa = math.cos(a), math.sin(a)
    return np.array([ca * v[0] - sa * v[1], sa * v[0] + ca * v[1]])


def steep_l(roi, phi_p, phi_q, theta_p, theta_q, outward=True, depth=0.35, lead=0.12, handle=0.5):
    """The family's L on ``roi`` between the ROI points at polar angles ``phi_p`` < ``phi_q``.

    Returns
    -------
    L : (N, 2) float array
        From P to Q.
    far : (2,) float array
        A point of the ROI opposite the apex (to keep that arc fixed: ``Step(..., fixed=far)``).
    """
    c = roi.mean(axis=0)
    size = cv.step_size(roi)
    ang = np.arctan2(roi[:, 1] - c[1], roi[:, 0] - c[0])

    def at(phi):
        i = int(np.argmin(np.abs(np.angle(np.exp(1j * (ang - phi))))))
        tng = roi[(i + 1) % len(roi)] - roi[i - 1]
        return i, roi[i], tng / np.hypot(*tng)

    _, P, tp = at(phi_p)
    _, Q, tq = at(phi_q)
    mid = 0.5 * (phi_p + phi_q)
    i, _, _ = at(mid)
    u = np.array([math.cos(mid), math.sin(mid)])
    rmid = float(np.hypot(*(roi[i] - c)))
    A = c + u * rmid * (1 + depth if outward else 1 - depth)
    tA = np.array([-u[1], u[0]])  # clockwise on screen at the apex
    s = -1.0 if outward else 1.0  # turning the tangent by -90 degrees points out of a clockwise loop
    dP = _rot(tp, s * math.radians(theta_p))
    dQ = _rot(-tq, -s * math.radians(theta_q))
    P1, Q1 = P + lead * size * dP, Q + lead * size * dQ
    t = np.linspace(0, 1, 40)[:, None]

    def bez(a, b, c_, d):
        return (1 - t) ** 3 * a + 3 * (1 - t) ** 2 * t * b + 3 * (1 - t) * t ** 2 * c_ + t ** 3 * d

    h1, h2 = handle * np.hypot(*(A - P1)), handle * np.hypot(*(A - Q1))
    line = np.linspace(0, 1, 8)[:, None]
    L = np.vstack([P + line * (P1 - P), bez(P1, P1 + h1 * dP, A - h1 * tA, A)[1:],
                   bez(A, A + h2 * tA, Q1 + h2 * dQ, Q1)[1:], (Q1 + line * (Q - Q1))[1:]])
    _, far, _ = at(mid + math.pi)
    return L, far


def drawn_ok(roi, L, clearance=0.005, away=0.1, moving=None):
    """Whether the drawn L meets the drawn ROI only at its ends, does not cross itself, and
    keeps ``clearance`` of the step's size from the fixed part of the ROI farther than
    ``away`` along L from its ends (an L that grazes the fixed arc is a different drawing
    problem). ``moving`` = (mid, half): the polar angles (about the ROI's centroid) of the
    moving arc, mid - half to mid + half; None: the whole ROI counts as fixed."""
    if _crossings(L[1:-1], False, roi, True) or len(self_intersections(L)):
        return False
    size = cv.step_size(roi)
    keep = np.ones(len(roi), bool)
    if moving is not None:
        c = roi.mean(axis=0)
        ang = np.arctan2(roi[:, 1] - c[1], roi[:, 0] - c[0])
        keep = np.abs(np.angle(np.exp(1j * (ang - moving[0])))) > moving[1]
    start = int(np.argmin(keep)) if not keep.all() else 0  # the fixed part from one end to the other
    part = np.roll(roi, -start, axis=0)[np.roll(keep, -start)]
    s = cv.arc_length(L)
    far = (s > away * size) & (s < s[-1] - away * size)
    d = cv.project(part, L[far], closed=bool(keep.all()))[0]
    return bool(np.all(d > clearance * size))


def family_step(kind, scale=1.0, phase=0.0, mid=0.0, half=0.9, theta_p=90.0, theta_q=90.0,
                outward=True, depth=0.35, lead=0.12):
    """A step of the family on a picture ``scale`` times 320 x 240; returns (step, shape, L).

    Check it with ``drawn_ok(step.roi, L, moving=(mid, half))``."""
    shape = (int(round(240 * scale)), int(round(320 * scale)))
    roi = roi_curve(kind, (160 * scale, 120 * scale), 60 * scale, phase)
    L, far = steep_l(roi, mid - half, mid + half, theta_p, theta_q, outward, depth, lead)
    return Step(roi, L, fixed=(float(far[0]), float(far[1]))), shape, L


def pipeline_folds(cons, options=None):
    """det(DW) over Λ as the pipeline measures it: the field fitted to ``cons``, evaluated over
    Λ's window at the pipeline's grid step (:func:`rgbnwarp.warp.auto_field_step`), and
    :func:`rgbnwarp.transport.fold_count` over Λ.

    Returns (min_det, n_folded, det window, (x0, y0) of the window).
    """
    from rgbnwarp._shared.box import mask_box
    from rgbnwarp.field import HBRBFField
    from rgbnwarp.warp.options import auto_field_step
    from rgbnwarp.transport import fold_count

    fld = HBRBFField.fit(cons.points, cons.displacements, cons.fixed if len(cons.fixed) else None)
    x0, y0, x1, y1 = mask_box(cons.target_region)
    win = (y1 - y0, x1 - x0)
    F, J = fld.on_grid(win, auto_field_step(win[0] * win[1]), origin=(x0, y0))
    dw = J + np.eye(2)
    region = cons.target_region[y0:y1, x0:x1]
    min_det, n_folded = fold_count(dw, region, warn=False)
    det = dw[..., 0, 0] * dw[..., 1, 1] - dw[..., 0, 1] * dw[..., 1, 0]
    return min_det, n_folded, det, (x0, y0)
