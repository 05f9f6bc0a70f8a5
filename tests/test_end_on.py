"""Parts seen end-on (fit/endon.py): a foot's inside follows its drawn outline, so the toe is not
squashed into a blade against the sole.

Hand cases on a grid "foot" whose bone points into the depth, and the fitted demo and a real
drawing measured independently: the foot's vertices cut into slices along the template's depth,
each slice's fitted height over its template height; the toe's slice keeps its share of the
foot's (before the warp, ARAP left the demo's toe tips at 0.49-0.56 of the foot's median ratio).
"""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.fit.endon import EndOnParts
from charanim_usd.fit.pipeline import template_arrays
from charanim_usd.fit.thickness import bone_directions
from charanim_usd.layers.fit import fit_character
from charanim_usd.usd.template import read_template


def _grid(n=9):
    """A square grid of points (n*n, 2) in [-1, 1]^2 and its boundary loop (counter-clockwise)."""
    u = np.linspace(-1.0, 1.0, n)
    xy = np.stack(np.meshgrid(u, u), -1).reshape(-1, 2)
    ij = [(0, j) for j in range(n)] + [(i, n - 1) for i in range(1, n)]
    ij += [(n - 1, j) for j in range(n - 2, -1, -1)] + [(i, 0) for i in range(n - 2, 0, -1)]
    loop = np.array([i * n + j for i, j in ij])
    return xy, loop


def _foot(axis):
    """A grid weighted fully to joint 0, whose child joint 1 lies along ``axis`` from it."""
    xy, loop = _grid()
    front = np.c_[xy, np.zeros(len(xy))]
    joints = np.array([[0.0, 0.0, 0.0], axis])
    ji = np.zeros((len(xy), 1), dtype=np.int64)
    jw = np.ones((len(xy), 1))
    return EndOnParts(front, joints, np.array([-1, 0]), ji, jw, loop), xy, loop


def test_the_inside_lands_on_the_outlines_affine_map():
    parts, xy, loop = _foot([0.0, 0.0, 1.0])
    A, b = np.array([[2.5, 0.3], [-0.2, 0.5]]), np.array([4.0, -1.0])
    fitted = xy.copy()  # ARAP's inside: left rigid, the outline stretched to the drawing
    fitted[loop] = xy[loop] @ A + b
    out, moved = parts.solve(fitted)
    assert moved == 1
    np.testing.assert_allclose(out, xy @ A + b, atol=1e-9)
    np.testing.assert_array_equal(out[loop], fitted[loop])  # the silhouette stays on the contour


def test_a_bent_outline_keeps_the_inside_within_it():
    from shapely.geometry import Point, Polygon

    parts, xy, loop = _foot([0.0, -0.3, 1.0])
    fitted = xy.copy()
    bend = lambda p: np.c_[3.0 * p[:, 0], 0.5 * p[:, 1] + 0.3 * p[:, 0] ** 2]
    fitted[loop] = bend(xy[loop])
    out, moved = parts.solve(fitted)
    assert moved == 1
    outline = Polygon(fitted[loop])
    inside = np.setdiff1d(np.arange(len(xy)), loop)
    assert all(outline.contains(Point(p)) for p in out[inside])
    # the inside follows the bend: within 0.05 of it where ARAP left it up to 2 units away
    assert np.abs(out[inside] - bend(xy[inside])).max() < 0.05
    assert np.abs(fitted[inside] - bend(xy[inside])).max() > 1.0


def test_parts_in_the_front_plane_or_turned_over_are_left_alone():
    parts, xy, loop = _foot([0.0, -1.0, 0.0])  # a shin: in the front plane
    assert parts.parts == []
    parts, xy, loop = _foot([0.0, 0.0, 1.0])
    mirrored = xy.copy()
    mirrored[loop] = xy[loop] * [-1.0, 1.0]  # the outline mirrored: the map would turn it over
    out, moved = parts.solve(mirrored)
    assert moved == 0 and np.array_equal(out, mirrored)
    flat = xy.copy()
    flat[loop] = xy[loop] * [1.0, 1e-3]  # the outline collapsed to a line
    out, moved = parts.solve(flat)
    assert moved == 0 and np.array_equal(out, flat)


def _tip_shares(template, result):
    """Per end-on part (joints whose bone's z share exceeds 0.8, with their end-on children):
    the toe slice's fitted-over-template height ratio over the median slice's, six slices along
    the template's depth of the vertices dominated by the part's joints."""
    front, _, _, ji, jw = template_arrays(template)
    _, share = bone_directions(template.to_front(template.joint_positions()), template.parents)
    fitted = template.to_front(np.concatenate(result.points_bind))
    dominant = ji[np.arange(len(ji)), np.argmax(jw, axis=1)]
    along = set(np.flatnonzero(share > 0.8).tolist())
    out = {}
    for root in (j for j in along if template.parents[j] not in along):
        part = [j for j in along if j == root or template.parents[j] == root]
        sel = np.isin(dominant, part)
        z = front[sel, 2]
        edges = np.linspace(z.min(), z.max(), 7)
        ratios = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (z >= lo) & (z <= hi)
            ratios.append(np.ptp(fitted[sel][m, 1]) / np.ptp(front[sel][m, 1]))
        out[template.joint_names[root]] = ratios[-1] / np.median(ratios)  # +z: the toes
    return out


@pytest.mark.parametrize("char", ["demo", "char1"])
def test_the_toe_keeps_its_share_of_the_foots_height(samples, request, char):
    template = read_template(samples / "template_humanoid.usda")
    if char == "demo":
        result = fit_character(template, samples / "character.png")
    else:
        d = request.getfixturevalue("realdata") / "images" / char
        result = fit_character(template, d / "texture.png", mask=d / "mask.png")
    shares = _tip_shares(template, result)
    assert len(shares) == 2, shares  # two feet
    assert min(shares.values()) >= 0.75, shares
    assert result.parameters["endOnParts"] == 2
