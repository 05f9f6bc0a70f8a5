"""The fitted character stands on the template's ground at rest: its lowest point is within 0.5% of
the height of the template's lowest point (the ground plane it stands on), on the bundled demo and on
real drawings fitted to the bundled template and to CesiumMan.

The fold repair can carry free vertices of the soles' back layer below the drawing's lowest point
(char2 on the bundled template: 2.3 cm of 171 cm); ``fit.repair.lift_to_ground`` puts them back
on it without turning triangles over.
"""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.fit.foldover import folded
from charanim_usd.fit.pipeline import template_arrays
from charanim_usd.layers.fit import fit_character
from charanim_usd.usd.template import read_template

TOLERANCE = 0.005  # of the template's height


def _ground_dip(template, result):
    """(lowest fitted point below the template's ground, template height), both in front-view units,
    from the skeleton-space points the fit writes."""
    tpl_front = template_arrays(template)[0]
    fitted = template.to_front(np.concatenate(result.points_bind))
    ground = float(tpl_front[:, 1].min())
    height = float(np.ptp(tpl_front[:, 1]))
    return ground - float(fitted[:, 1].min()), height


@pytest.mark.parametrize(
    "rig, char",
    [
        ("bundled", "demo"),
        ("bundled", "char1"),
        ("bundled", "char2"),
        ("cesium", "char1"),
        ("cesium", "char2"),
    ],
)
def test_soles_on_the_ground_at_rest(samples, request, rig, char):
    needs_real = rig == "cesium" or char != "demo"
    realdata = request.getfixturevalue("realdata") if needs_real else None  # skips without it
    path = samples / "template_humanoid.usda" if rig == "bundled" else realdata / "rigs" / "CesiumMan.usdz"
    template = read_template(path)
    if char == "demo":
        result = fit_character(template, samples / "character.png")
    else:
        d = realdata / "images" / char
        result = fit_character(template, d / "texture.png", mask=d / "mask.png")
    dip, height = _ground_dip(template, result)
    assert dip <= TOLERANCE * height, f"lowest point {dip:.4g} below the ground ({100 * dip / height:.2f}%)"
    # nothing turned over by the lift: the front-facing triangles keep their orientation
    front, faces = template_arrays(template)[:2]
    assert not folded(front[:, :2], result.front_points[:, :2], faces).any()
    assert result.iou > 0.9
