"""Tiled field evaluation equals the untiled path, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from rgbnwarp.field import tiling as T
from rgbnwarp.constraints import build_constraints
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError
from rgbnwarp.field import HBRBFField

SHAPE = (240, 320)


@pytest.fixture(scope="module")
def scene():
    """The demo scene, its step's field, and the window of its target region."""
    rgbn, _ = render_scene(SHAPE)
    cons = build_constraints(demo_sketch(SHAPE).steps[0], SHAPE)
    fld = HBRBFField.fit(cons.points, cons.displacements, cons.fixed)
    rows = np.flatnonzero(cons.target_region.any(axis=1))
    cols = np.flatnonzero(cons.target_region.any(axis=0))
    origin = (int(cols[0]), int(rows[0]))
    window = (int(rows[-1]) + 1 - origin[1], int(cols[-1]) + 1 - origin[0])
    return rgbn, fld, window, origin


@pytest.mark.parametrize("step", [1, 2, 3, 4])
@pytest.mark.parametrize("tile", [37, 64])  # tile 16 and more: the sweep below
def test_tiled_field_equals_on_grid(scene, step, tile):
    _, fld, window, origin = scene
    whole = fld.on_grid(window, step, origin=origin)
    tiled = T.field_on_grid(fld, window, step, origin=origin, tile=tile)
    assert np.array_equal(tiled.displacement, whole.displacement)
    assert np.array_equal(tiled.jacobian, whole.jacobian)
    assert tiled.step == step and tiled.origin == origin
    # each tile measures its own sample: at least as many pixels near the samples
    assert (tiled.max_error_px == 0.0) == (step == 1)
    assert tiled.max_error_px < 0.05


@pytest.mark.slow
def test_tiled_field_over_the_whole_picture_with_refinement_everywhere(scene):
    """A window holding every sample (and samples on tile edges) with a strict tolerance."""
    _, fld, _, _ = scene
    whole = fld.on_grid(SHAPE, 4, origin=(0, 0), tol=1e-4)
    tiled = T.field_on_grid(fld, SHAPE, 4, origin=(0, 0), tile=24, tol=1e-4, scheduler="synchronous")
    assert np.array_equal(tiled.displacement, whole.displacement)
    assert np.array_equal(tiled.jacobian, whole.jacobian)


def test_the_halo_is_what_makes_tiles_exact(scene, monkeypatch):
    """Without the padding, the coarse grid's refinement differs at tile edges (so the test above can fail)."""
    _, fld, window, origin = scene
    whole = fld.on_grid(window, 4, origin=origin)
    monkeypatch.setattr(T, "tile_halo", lambda step: 0)
    bare = T.field_on_grid(fld, window, 4, origin=origin, tile=16)
    assert not np.array_equal(bare.displacement, whole.displacement)


@pytest.mark.slow
@pytest.mark.parametrize("tol", [1e-4, 1e-3, 3e-3, 0.01, 0.03])
def test_tiling_is_bit_identical_for_every_tolerance_step_and_tile(scene, tol):
    """The sweep that found the phase bug (tiles aligned to 2·step while the refinement rule
    checks every third cell): every (tol, step, tile), including strict tolerances that
    refine many cells, gives the untiled bits."""
    _, fld, window, origin = scene
    for step in (2, 3, 4, 6, 8):
        whole = fld.on_grid(window, step, origin=origin, tol=tol)
        for tile in (16, 40, 64, 100):
            tiled = T.field_on_grid(fld, window, step, origin=origin, tile=tile, tol=tol)
            assert np.array_equal(tiled.displacement, whole.displacement), (step, tile)
            assert np.array_equal(tiled.jacobian, whole.jacobian), (step, tile)


@pytest.mark.slow
def test_tiles_keep_the_phase_of_the_checked_cells(scene, monkeypatch):
    """Tiles aligned to 2·step (the old rule) break the every-third-cell check at a strict tol
    (up to 3e-4 px off here; the rule's own alignment gives the bits, see the sweep)."""
    from rgbnwarp.field import _grid

    _, fld, window, origin = scene
    whole = fld.on_grid(window, 4, origin=origin, tol=1e-4)
    monkeypatch.setattr(T, "tile_alignment", lambda step: 2 * step)
    monkeypatch.setattr(T, "tile_halo", lambda step: 6 * step)
    assert _grid.CHECK_EVERY == 3
    old = T.field_on_grid(fld, window, 4, origin=origin, tile=16, tol=1e-4)
    assert not np.array_equal(old.displacement, whole.displacement)


def test_field_blocks_are_lazy_tiles(scene):
    _, fld, window, origin = scene
    F, J, err = T.field_blocks(fld, window, 2, origin=origin, tile=50)  # rounded up to 54 (3 * step)
    assert F.chunks[0][0] == 54 and F.chunks[1][0] == 54
    assert F.shape == window + (2,) and J.shape == window + (2, 2)
    assert err.shape == (len(F.chunks[0]), len(F.chunks[1]), 2)
    whole = fld.on_grid(window, 2, origin=origin)
    assert np.array_equal(F[60:110, 10:90].compute(scheduler="synchronous"),
                          whole.displacement[60:110, 10:90])


def test_bad_tile(scene):
    _, fld, window, origin = scene
    with pytest.raises(InputError, match=r"tile: expected a positive tile side in pixels, got 0"):
        T.field_on_grid(fld, window, 1, origin=origin, tile=0)
    with pytest.raises(InputError, match=r"step: expected a positive integer"):
        T.field_blocks(fld, window, 0, origin=origin)


def test_tile_grid_covers_the_window():
    rows, cols = T.tile_grid((100, 33), 32)
    assert rows == (32, 32, 32, 4) and cols == (32, 1)


def test_pipeline_with_tiled_field_gives_the_same_picture(monkeypatch):
    """What the pipeline gets when its on_grid call goes through field_on_grid (coarse grid)."""
    from rgbnwarp.warp.run import warp

    shape = (96, 128)
    rgbn, _ = render_scene(shape)
    sketch = demo_sketch(shape)
    field_step = 4
    want = warp(rgbn, sketch, field_step=field_step)
    untiled = HBRBFField.on_grid

    class Untiled:  # what field_on_grid evaluates each tile with
        def __init__(self, field):
            self.field = field

        def on_grid(self, *args, **kwargs):
            return untiled(self.field, *args, **kwargs)

    calls = []

    def tiled(self, shape, step=1, *, origin=(0, 0), **kwargs):
        calls.append(shape)
        return T.field_on_grid(Untiled(self), shape, step, origin=origin, tile=16, **kwargs)

    monkeypatch.setattr(HBRBFField, "on_grid", tiled)
    got = warp(rgbn, sketch, field_step=field_step)
    assert calls and max(calls[0]) > 16  # more than one tile
    for name in ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                 "uncovered", "known"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
