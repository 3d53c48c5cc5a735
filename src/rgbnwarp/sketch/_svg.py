"""Sketches from SVG drawings (Inkscape, Illustrator): :func:`from_svg`.

Named elements (``roi``, ``target``, ``skeleton-source-N`` / ``skeleton-target-N``,
``highlight*``, ``midtone*``, ``split*``) become one step's curves; transforms, units and the
viewBox are applied and curves flattened to chords of at most :data:`SVG_FLATTEN_PX` pixels.

Conventions: points are pixel (x, y) = (column, row), y down; the picture's rectangle spans
pixel edges (README, "Conventions").
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ..errors import SketchError
from .model import LightStrokes, Sketch, Skeleton, Step, validate


# -- SVG import --------------------------------------------------------------------

_SKELETON_RE = re.compile(r"^skeleton-(source|target)-(\d+)$")
#: Curves are flattened so that chords are at most this long (image pixels).
SVG_FLATTEN_PX = 0.25


def _svg_name(element):
    """The recognised sketch name of an SVG element (own label, own id, then inherited label)."""
    label_key = "{http://www.inkscape.org/namespaces/inkscape}label"
    own = element.values.get("attributes", {})
    candidates = [own.get(label_key), own.get("id"), element.values.get(label_key)]
    for c in candidates:
        if not c:
            continue
        # Illustrator makes duplicate names unique with a "_1_" suffix
        name = re.sub(r"_\d+_$", "", str(c).strip().lower())
        if name in ("roi", "target") or _SKELETON_RE.match(name):
            return name
        for prefix in ("highlight", "midtone", "split"):
            if name.startswith(prefix):
                return prefix
    return None


_PATH_TOKEN = re.compile(r"[MmLlHhVvCcSsQqTtAaZz]|[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_PATH_ARITY = {"m": 2, "l": 2, "h": 1, "v": 1, "c": 6, "s": 4, "q": 4, "t": 2, "a": 7, "z": 0}


def _path_data_problem(d):
    """Why SVG path data ``d`` is malformed (a short text), or None when it reads cleanly.

    svgelements stops quietly at the first bad token (keeping what came before), so a
    typo would silently drop the rest of a curve or split it; this checks the whole text.
    """
    d = str(d)
    rest = _PATH_TOKEN.sub(" ", d)
    bad = re.search(r"[^\s,]", rest)
    if bad:
        return f"unexpected {rest[bad.start():bad.start() + 10].split()[0]!r}"
    tokens = _PATH_TOKEN.findall(d)
    if not tokens:
        return None
    if tokens[0] not in "Mm":
        return f"starts with {tokens[0]!r} instead of a moveto (M)"
    i = 0
    while i < len(tokens):
        cmd = tokens[i]
        j = i + 1
        while j < len(tokens) and tokens[j][-1] not in "MmLlHhVvCcSsQqTtAaZz":
            j += 1
        n, arity = j - i - 1, _PATH_ARITY[cmd.lower()]
        # arcs may run their two flags into the next number ("a5 5 0 1120 20"): not counted
        if arity == 0 and n or arity and (n == 0 or (cmd.lower() != "a" and n % arity)):
            return f"{cmd!r} has {n} number(s), expected {'none' if not arity else f'a multiple of {arity}'}"
        i = j
    return None


#: Most points all curves of one SVG may flatten to (a guard against huge scale()
#: transforms and absurd curves: a million points is a 250,000-px-long curve).
SVG_MAX_POINTS = 1_000_000
#: Largest SVG file read (bytes).
SVG_MAX_BYTES = 64 * 1024 * 1024
#: Longest attribute value (characters): svgelements reads the file in 16 KiB pieces, and the
#: XML parser scans a value again at every piece, so a value of n characters costs n² / 16 KiB
#: (50 MB: over a minute). An embedded photo of 6 MB (base64) fits; link larger ones.
SVG_MAX_ATTRIBUTE_CHARS = 8 * 1024 * 1024
#: Most elements one SVG may hold once every ``<use>`` is expanded (svgelements makes an
#: object of each: ten levels of ten ``<use>`` of each other are 10 000 000 of them).
SVG_MAX_ELEMENTS = 50_000
#: Most characters and numbers of path data (``d``) in all of a drawing's paths: svgelements
#: parses about 50 000 segments a second here, and 2 000 000 numbers are some 330 000
#: Bézier segments, far more than a drawing's hand-drawn curves hold.
SVG_MAX_PATH_CHARS = 8 * 1024 * 1024
SVG_MAX_PATH_NUMBERS = 2_000_000
#: Skeleton numbers (``skeleton-source-N``) have at most this many digits.
_MAX_SKELETON_DIGITS = 6

_LENGTH_RE = re.compile(r"\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\s*(?:px|pt|pc|mm|cm|in|em|ex|%)?\s*",
                        re.IGNORECASE)
_NUMBER_RE = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_GEOMETRY = ("x", "y", "width", "height", "cx", "cy", "r", "rx", "ry", "x1", "y1", "x2", "y2")
_XLINK_HREF = "{http://www.w3.org/1999/xlink}href"


def _local(tag):
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else ""


def _label(element):
    ident = element.get("id")
    tag = _local(element.tag)
    return f"<{tag} id={ident[:40]!r}>" if ident else f"<{tag}>"


def _prescan(path, src):
    """Check an SVG file before svgelements reads it, in one pass of the XML parser.

    Refuses (SketchError, before any of the work they would cost): a file over
    :data:`SVG_MAX_BYTES` or with an attribute over :data:`SVG_MAX_ATTRIBUTE_CHARS`; more than :data:`SVG_MAX_ELEMENTS` elements once ``<use>``
    references are expanded (and ``<use>`` cycles); path data over
    :data:`SVG_MAX_PATH_CHARS` or :data:`SVG_MAX_PATH_NUMBERS`; and numbers svgelements
    would read as something else: a geometry attribute (``cx="NaN"``, ``width="abc"``)
    that is not a length, and a ``viewBox`` that is not four finite numbers with a
    positive width and height (svgelements reads ``NaN`` as 0, or drops the box).
    """
    import xml.etree.ElementTree as ET

    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise SketchError(["no such SVG file; check the path"], src) from None
    except OSError as exc:
        raise SketchError([f"cannot read the SVG ({exc.strerror})"], src) from None
    if not path.is_file():
        raise SketchError(["is not a regular file; give the SVG drawing"], src)
    if size > SVG_MAX_BYTES:
        raise SketchError([f"the SVG is {size / 2**20:.0f} MiB, over the limit of "
                           f"{SVG_MAX_BYTES // 2**20} MiB; save the drawing without embedded pictures"], src)
    try:
        # the whole file in one piece: the parser scans each value once (see SVG_MAX_ATTRIBUTE_CHARS)
        root = ET.fromstring(path.read_bytes())
    except OSError as exc:
        raise SketchError([f"cannot read the SVG ({exc.strerror})"], src) from None
    except (ET.ParseError, ValueError) as exc:
        raise SketchError([f"cannot parse the SVG ({type(exc).__name__}: {exc})"], src) from None
    except RecursionError:
        raise SketchError(["cannot parse the SVG: nested too deeply"], src) from None
    problems = []
    box = root.get("viewBox")
    if box is not None:
        parts = [p for p in re.split(r"[\s,]+", box.strip()) if p]
        ok = len(parts) == 4 and all(_NUMBER_RE.fullmatch(p) for p in parts)
        values = [float(p) for p in parts] if ok else []
        if not ok or not all(math.isfinite(v) for v in values) or values[2] <= 0 or values[3] <= 0:
            problems.append(f"viewBox={box[:60]!r}: must be four finite numbers (min-x min-y width height), "
                            "the width and height above 0")
    ids = {}
    chars = numbers = 0
    for el in root.iter():
        ident = el.get("id")
        if ident is not None:
            ids.setdefault(ident, el)
        for name, value in el.attrib.items():
            if len(value) > SVG_MAX_ATTRIBUTE_CHARS:
                raise SketchError([f"{_label(el)}: its {_local(name)} attribute holds {len(value):,} characters, "
                                   f"over the limit of {SVG_MAX_ATTRIBUTE_CHARS:,} (an embedded picture: link "
                                   "it instead; a path: simplify it)"], src)
        for name in _GEOMETRY:
            value = el.get(name)
            if value is not None and not _LENGTH_RE.fullmatch(value):
                problems.append(f"{_label(el)}: {name}={value[:40]!r} is not a number (a length such as "
                                "12.5 or 3mm)")
            elif value is not None and not math.isfinite(float(_NUMBER_RE.search(value).group())):
                problems.append(f"{_label(el)}: {name}={value[:40]!r} is not a finite number")
        points = el.get("points")
        if points is not None and _NUMBER_RE.sub(" ", points).strip(" \t\r\n,"):
            problems.append(f"{_label(el)}: points= holds something other than numbers")
        d = el.get("d")
        if d is not None and _local(el.tag) == "path":
            chars += len(d)
            if chars > SVG_MAX_PATH_CHARS:
                raise SketchError([f"the drawing's path data is over {SVG_MAX_PATH_CHARS:,} characters; "
                                   "simplify its paths (a sketch needs a few curves)"], src)
            numbers += len(_NUMBER_RE.findall(d))
            if numbers > SVG_MAX_PATH_NUMBERS:
                raise SketchError([f"the drawing's paths hold more than {SVG_MAX_PATH_NUMBERS:,} numbers; "
                                   "simplify its paths (a sketch needs a few curves)"], src)
        if len(problems) >= 5:
            break
    if problems:
        raise SketchError(problems, src)

    memo, active = {}, set()

    def expanded(el):
        """Elements under ``el`` (itself included) with every ``<use>`` expanded."""
        key = id(el)
        if key in memo:
            return memo[key]
        if key in active:
            raise SketchError([f"{_label(el)}: a <use> refers (through others) to an element that holds "
                               "it, which would repeat forever; fix the reference"], src)
        active.add(key)
        n = 1
        for child in el:
            n += expanded(child)
            if n > SVG_MAX_ELEMENTS:
                break
        if _local(el.tag) == "use":
            href = el.get(_XLINK_HREF) or el.get("href") or ""
            target = ids.get(href[1:]) if href.startswith("#") else None
            if target is not None:
                n += expanded(target)
        active.discard(key)
        memo[key] = n
        if n > SVG_MAX_ELEMENTS:
            raise SketchError([f"the drawing holds more than {SVG_MAX_ELEMENTS:,} elements once its <use> "
                               "references are expanded; a sketch needs a few curves (remove the "
                               "repeated copies)"], src)
        return n

    try:
        expanded(root)
    except RecursionError:
        raise SketchError(["the SVG is nested too deeply (groups and <use> references inside each "
                           "other more than about a thousand levels)"], src) from None


def _flatten(shape, to_px, scale, budget, name="a curve"):
    """Subpaths of an svgelements shape as lists of ``(N, 2)`` arrays and closed flags.

    The shape's own transform (rotate/skew that svgelements keeps on ``<rect>``,
    ``<circle>``, ``<ellipse>`` instead of applying it) is applied to the flattened
    points here, so chords are measured in image pixels after it. ``budget`` is a
    one-item list holding how many points may still be made (:data:`SVG_MAX_POINTS`
    in all); exceeding it raises ValueError with a message.
    """
    import svgelements as se

    m = shape.transform
    lin = np.array([[m.a, m.c], [m.b, m.d]], dtype=np.float64)
    off = np.array([m.e, m.f], dtype=np.float64)
    if not (np.isfinite(lin).all() and np.isfinite(off).all()):
        raise ValueError(f"{name}: its transform is not finite")
    # a chord of length l in the shape's own space is at most sigma_max * l after the transform
    local_scale = scale * float(np.linalg.norm(lin, 2))

    def spend(n):
        budget[0] -= n
        if budget[0] < 0:
            raise ValueError(
                f"{name}: flattening the drawing needs more than {SVG_MAX_POINTS:,} points at "
                f"{SVG_FLATTEN_PX} px chords (a curve hundreds of thousands of pixels long after its "
                "transforms); check scale() transforms, units and the image_size")

    out = []
    subpaths, pts, closed = [], [], False
    for seg in shape.segments(transformed=False):
        if isinstance(seg, se.Move):
            if pts:
                subpaths.append((pts, closed))
            pts, closed = [], False
            if seg.end is not None:
                pts.append((seg.end.x, seg.end.y))
                spend(1)
        elif isinstance(seg, se.Close):
            closed = True
            if seg.end is not None:
                pts.append((seg.end.x, seg.end.y))
                spend(1)
        elif isinstance(seg, se.Line):
            pts.append((seg.end.x, seg.end.y))
            spend(1)
        else:
            length = seg.length(error=1e-4) * local_scale
            if not math.isfinite(length):
                raise ValueError(f"{name}: a curve segment has no finite length")
            n = max(2, int(math.ceil(min(length / SVG_FLATTEN_PX, 4.0 * SVG_MAX_POINTS))))
            spend(n)
            start = np.array([[seg.start.x, seg.start.y]])
            while True:  # parameter speed varies along a curve: refine until chords are short
                p = np.asarray(seg.npoint(np.linspace(0.0, 1.0, n + 1)[1:]), dtype=np.float64)
                chords = np.hypot(*np.diff(np.vstack([start, p]), axis=0).T) * local_scale
                if chords.max() <= SVG_FLATTEN_PX or n > 1_000_000:
                    break
                spend(n)
                n *= 2
            pts.extend(map(tuple, p))
    if pts:
        subpaths.append((pts, closed))
    for pts, closed in subpaths:
        arr = np.asarray(pts, dtype=np.float64) @ lin.T + off
        arr = to_px(arr)
        keep = np.ones(len(arr), bool)
        keep[1:] = np.any(np.abs(np.diff(arr, axis=0)) > 1e-9, axis=1)
        out.append((arr[keep], closed))
    return out


def from_svg(path, *, image_size=None) -> Sketch:
    """Build a one-step sketch from an SVG drawing (Inkscape, Illustrator, ...).

    Elements are picked by ``inkscape:label`` or ``id`` (case-insensitive):
    ``roi``, ``target``, ``skeleton-source-N`` / ``skeleton-target-N``, and
    names starting with ``highlight``, ``midtone`` or ``split``. A group with
    such a name (an Inkscape layer label, an Illustrator layer id) passes it
    to its children; Illustrator's ``_1_`` suffixes are ignored. Transforms, units and viewBox are
    applied; Béziers and arcs are flattened to chords of at most
    :data:`SVG_FLATTEN_PX` image pixels.

    Parameters
    ----------
    path : str or Path
    image_size : (W, H), optional
        Size of the picture the drawing was made over. The picture's rectangle
        in the drawing is the first ``<image>`` element when there is one, else
        the whole page (viewBox). Without ``image_size`` the picture has the
        ``<image>`` element's width/height, else the viewBox's (or the page's
        width/height), one user unit per pixel.

    Conventions
    -----------
    The picture's rectangle spans pixel edges, so a drawing coordinate at the
    rectangle's top-left corner is pixel ``(-0.5, -0.5)`` and the centre of the
    first pixel is ``(0, 0)``.
    """
    import svgelements as se

    path = Path(path)
    src = str(path)
    _prescan(path, src)  # bounded work and plain numbers, before svgelements reads it
    try:
        svg = se.SVG.parse(str(path))
    except FileNotFoundError:
        raise SketchError(["no such SVG file; check the path"], src) from None
    except Exception as exc:  # svgelements raises assorted parser errors
        raise SketchError([f"cannot parse the SVG ({type(exc).__name__}: {exc})"], src) from None
    rect, natural = _picture_rect(svg, se, src)
    size = natural if image_size is None else (float(image_size[0]), float(image_size[1]))
    sx, sy = size[0] / rect[2], size[1] / rect[3]

    def to_px(p):
        return np.column_stack([(p[:, 0] - rect[0]) * sx - 0.5, (p[:, 1] - rect[1]) * sy - 0.5])

    curves = _named_curves(_named_shapes(svg, se), se, to_px, max(sx, sy), src)
    problems = []
    steps = _steps(curves, problems, src)
    light = None
    if "highlight" in curves or "midtone" in curves:
        light = LightStrokes(
            [s for s, _ in curves.get("highlight", [])], [s for s, _ in curves.get("midtone", [])]
        )
    if problems:
        raise SketchError(problems, src)
    sketch = Sketch(steps, light)
    if not steps and light is None:
        raise SketchError(
            ["found no paths named roi, target, highlight… or midtone… (by id or inkscape:label)"], src
        )
    shape = (int(round(size[1])), int(round(size[0])))
    validate(sketch, shape, source=src)
    return sketch


def _picture_rect(svg, se, src):
    """The picture's rectangle in the drawing (x, y, width, height: the first ``<image>``, else
    the page) and its natural size in pixels; SketchError when it has no finite area."""
    images = [e for e in svg.elements() if isinstance(e, se.Image)]
    if images:
        im = images[0]
        m = im.transform
        x0, y0 = m.point_in_matrix_space((im.x, im.y))
        x1, y1 = m.point_in_matrix_space((im.x + im.width, im.y + im.height))
        rect = (min(x0, x1), min(y0, y1), abs(x1 - x0), abs(y1 - y0))
        natural = (float(im.width), float(im.height))
    else:
        width, height = float(svg.width), float(svg.height)
        rect = (0.0, 0.0, width, height)
        vb = svg.viewbox
        natural = (float(vb.width), float(vb.height)) if vb is not None else (width, height)
    if not all(math.isfinite(v) for v in (*rect, *natural)) or rect[2] <= 0 or rect[3] <= 0:
        raise SketchError(["the picture's rectangle (image element or page) has no area, or no finite "
                           "size"], src)
    return rect, natural


def _named_shapes(svg, se):
    """{name: [shape, ...]} of the drawing's named shapes, in document order."""
    found = {}

    def walk(group, inherited):
        # a group's name (Inkscape layer label, Illustrator layer id) passes to its children
        for child in group:
            name = _svg_name(child) or inherited
            if isinstance(child, se.Group):
                walk(child, name)
            elif isinstance(child, se.Shape) and name is not None:
                found.setdefault(name, []).append(child)

    walk(svg, None)
    return found


def _named_curves(found, se, to_px, scale, src):
    """{name: [(points in pixels, closed), ...]}: every named shape flattened (a ``split`` circle:
    its centre), within one budget of points; SketchError for broken path data."""
    curves = {}
    budget = [SVG_MAX_POINTS]
    for name, elems in found.items():
        subs = []
        for e in elems:
            if name == "split" and isinstance(e, se.Circle):
                c = e.implicit_center if hasattr(e, "implicit_center") else None
                cx, cy = (c.x, c.y) if c is not None else (e.cx, e.cy)
                subs.append((to_px(np.array([[cx, cy]], dtype=np.float64)), False))
            else:
                raw = e.values.get("d") if isinstance(e, se.Path) else None
                why = _path_data_problem(raw) if raw is not None else None
                if why:
                    label = e.values.get("attributes", {}).get("id") or name
                    raise SketchError([f"{name}: the path data (d attribute) of {label!r} is broken "
                                       f"({why}); fix the path in the drawing program"], src)
                try:
                    subs.extend(_flatten(e, to_px, scale, budget, name))
                except ValueError as exc:
                    raise SketchError([str(exc)], src) from None
        curves[name] = subs
    return curves


def _steps(curves, problems, src):
    """The one step the curves name (none without roi and target), its problems into ``problems``."""
    steps = []
    if not ("roi" in curves or "target" in curves):
        return steps
    for name in ("roi", "target"):
        if len(curves.get(name, [])) != 1:
            problems.append(
                f"{name}: expected one path named {name!r}, found {len(curves.get(name, []))} "
                "(sub)paths; label exactly one"
            )
    skeletons = _skeletons(curves, problems, src)
    if not problems:
        target, closed = curves["target"][0]
        if closed and len(target) > 1 and np.hypot(*(target[0] - target[-1])) > 1e-9:
            target = np.vstack([target, target[:1]])  # a closed SVG path: its ends coincide
        split = [p for sub, _ in curves.get("split", []) for p in sub]
        steps.append(
            Step(
                roi=curves["roi"][0][0],
                target=target,
                skeletons=skeletons,
                split_points=np.array(split, dtype=np.float64).reshape(-1, 2),
            )
        )
    return steps


def _skeletons(curves, problems, src):
    """The skeletons ``skeleton-source-N`` / ``skeleton-target-N`` in the order of N."""
    skeletons = []
    long = [n for n in curves if _SKELETON_RE.match(n) and len(_SKELETON_RE.match(n).group(2))
            > _MAX_SKELETON_DIGITS]
    if long:
        raise SketchError([f"{long[0][:40]}...: a skeleton's number has "
                           f"{len(_SKELETON_RE.match(long[0]).group(2))} digits (at most "
                           f"{_MAX_SKELETON_DIGITS}); number the skeletons 1, 2, 3, ..."], src)
    numbers = sorted({int(_SKELETON_RE.match(n).group(2)) for n in curves if _SKELETON_RE.match(n)})
    for n in numbers:
        parts = {}
        for part in ("source", "target"):
            subs = curves.get(f"skeleton-{part}-{n}", [])
            if len(subs) != 1:
                problems.append(
                    f"skeleton-{part}-{n}: expected one path, found {len(subs)}; every skeleton "
                    "needs exactly one source and one target path"
                )
            else:
                parts[part] = subs[0][0]
        if len(parts) == 2:
            skeletons.append(Skeleton(parts["source"], parts["target"]))
    return skeletons
