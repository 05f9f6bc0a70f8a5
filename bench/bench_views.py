"""Benchmark: view quality of textured characters, measured from their written stages.

Run: python bench/bench_views.py RUN_DIR [RUN_DIR ...]  (directories written by ``charanim demo``
or ``charanim run``: ``character.usda`` with its animation, ``fit.usdc``)

For each run: :func:`charanim_usd.checks.views.view_quality` of ``character.usda`` at rest and at
the middle of its time range (mid-walk), read through UsdSkel and the bound texture
(:func:`charanim_usd.layers.view_stage.read_view_stage`), next to the same-run baseline: ``fit.usdc``
re-textured with ``back="mirror"`` and no outline (the front mirrored onto the back, the outline
left in the colours; its sides still take the colours inside the silhouette), measured at rest
with the same outline colour. The side figure is given for the front and back views (side-facing
relative to the drawing's view, where a projection smears the silhouette's pixel) and as the largest
over 8 views around the character at rest and mid-walk (at 90 degrees the front itself faces
sideways, with the drawing's interior strokes on it). Targets (issue 15): back detail
correlation <= 0.2, side-facing area in outline colour <= 1 % (every view, rest and mid-walk),
front fidelity <= 2/255 away from the outline band. Also: the fine detail of the feet and hands seen
from around (:func:`charanim_usd.checks.views.extremity_detail`, over the drawing's own: a torn
or spiky texture is well above 1) and the soles at rest (the lowest point over the template's,
in heights; target within 0.5 %). And the outline shell's line from the front and the back at
rest (:func:`charanim_usd.checks.views.outline_line`, renders with and without the shell): its
pieces (a clean line is one), the share of the silhouette's rim it covers, the share of the shell
drawn over the body, its thickness in pixels (600 x 700 views), next to the pieces of the
drawing's own outline band. Prints the load average: the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from charanim_usd.checks.views import extremity_detail, view_quality
from charanim_usd.layers.material import texture_character
from charanim_usd.layers.view_stage import read_view_stage


def measure(stage, times=(), colour=None):
    """(ViewQuality, ViewStage) of one stage."""
    vs = read_view_stage(stage, times)
    ink = vs.outline_colour if colour is None else colour
    if ink is None:  # no shell: the colour along the silhouette is what a smear would show
        from scipy import ndimage

        ring = vs.mask & (ndimage.distance_transform_edt(vs.mask) <= 2)
        ink = np.median(vs.drawing[ring], axis=0)
    # the shell stands out by half the drawn line: the band is twice the line's width (a mask drawn
    # a little wider than the line leaves a margin before it) plus 2 pixels
    band = 4.0 * vs.outline_px + 2.0 if vs.outline_px > 0 else 0.0
    q = view_quality(
        vs.corners,
        vs.corner_st,
        vs.texture,
        vs.drawing,
        vs.mask,
        vs.pixel_to_stage,
        ink,
        band_px=band,
        posed_corners=[vs.posed[t] for t in times],
        drawn_corners=vs.drawn,
    )
    return q, vs, ink


def extremities(vs, times):
    """Fine detail of the feet and hands seen around the character over the drawing's there
    (:func:`charanim_usd.checks.views.extremity_detail`), at rest and at each time: largest ratio."""
    out = {}
    for name, part in vs.extremities.items():
        if part.sum() < 4:
            continue
        ratios = [
            extremity_detail(
                c, vs.corner_st, vs.texture, vs.drawing, vs.pixel_to_stage, part, rest_corners=vs.on_drawing
            )["ratio"]
            for c in [vs.corners] + [vs.posed[t] for t in times]
        ]
        out[name] = max(ratios)
    return out


def lowest_and_height(path):
    """(lowest y, height) of a stage's skinned meshes at the bind pose in front view (y up),
    through UsdSkel, outline shells left out."""
    from pxr import Gf, Usd, Vt

    from charanim_usd.usd.outline import is_outline_shell
    from charanim_usd.usd.skinning import UsdSkelEvaluator
    from charanim_usd.usd.stage import open_stage
    from charanim_usd.usd.template import read_template

    tpl = read_template(path)
    stage = open_stage(path, "stage")
    evaluator = UsdSkelEvaluator(stage, tpl.skel_root_path)
    identity = Vt.Matrix4dArray([Gf.Matrix4d(1.0)] * len(tpl.joints))
    ys = [
        tpl.to_front(evaluator.skinned_points(m.path, m.points, identity, Usd.TimeCode.EarliestTime()))[:, 1]
        for m in tpl.meshes
        if not is_outline_shell(stage.GetPrimAtPath(m.path))
    ]
    y = np.concatenate(ys)
    return float(y.min()), float(np.ptp(y))


def soles(run):
    """The character's lowest point at rest above the template's (the ground it stands on), as a
    share of the character's height (issue 15: within 0.5 %); None without the run's template copy."""
    copies = sorted((run / "template").glob("*.usd*"))
    if not copies:
        return None
    ground, _ = lowest_and_height(copies[0])
    low, height = lowest_and_height(run / "character.usda")
    return (low - ground) / height


def shell_line(run):
    """The outline shell's line in the front and back views at rest, and the drawing's own line's
    pieces; None where no preview renderer works or the run has no shell."""
    from scipy import ndimage

    from charanim_usd.checks.views import outline_line
    from charanim_usd.preview.gl import BACKGROUND, renderer_status
    from charanim_usd.preview.sheet import shell_views
    from charanim_usd.texture.strokes import find_outline

    if renderer_status() is not None:
        return None
    vs = read_view_stage(run / "character.usda")
    if vs.outline_colour is None:
        return None
    figures = {
        yaw: outline_line(a, b, BACKGROUND) for yaw, (a, b) in shell_views(run / "character.usda").items()
    }
    band = find_outline(vs.drawing, vs.mask).band
    drawn = int((np.bincount(ndimage.label(band, structure=np.ones((3, 3)))[0].ravel())[1:] >= 4).sum())
    return figures, drawn


def line(name, q):
    shares = q.side_outline_share
    front_view = max(shares.get(0, 0.0), shares.get(180, 0.0))
    every = max(shares.values(), default=0.0)
    seen = max((q.side_outline_seen or {}).values(), default=0.0)
    mae = max(q.front_mae) * 255
    return (
        f"{name:28s} back corr {q.back_detail_correlation:6.3f}  side outline: front/back view "
        f"{front_view * 100:5.2f} %, largest of 8 views at rest and mid-walk {every * 100:5.2f} % "
        f"(seen pixels {seen * 100:5.2f} %)  front {mae:5.2f}/255"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f}")
    for run in args.runs:
        stage = run / "character.usda"
        from pxr import Usd

        s = Usd.Stage.Open(str(stage))
        mid = 0.5 * (s.GetStartTimeCode() + s.GetEndTimeCode())
        del s
        t0 = time.perf_counter()
        q, vs, ink = measure(stage, times=[mid])
        dt = time.perf_counter() - t0
        print(line(f"{run.name} (default)", q), f" [{dt:.1f} s, outline {vs.outline_px:.1f} px]")
        ext = extremities(vs, [mid])
        sole = soles(run)
        print(
            f"{'':28s} detail seen around / drawn: "
            + ", ".join(f"{k} {v:.2f}" for k, v in ext.items())
            + ("" if sole is None else f"; soles at rest {sole * 100:+.2f} % of the height off the ground")
        )
        shell = shell_line(run)
        if shell is not None:
            figures, drawn = shell
            print(
                f"{'':28s} outline line (front, back): "
                + ", ".join(
                    f"{int(yaw)} deg {f['pieces']} pieces, rim {f['rim'] * 100:.1f} %, over the body "
                    f"{f['overBody'] * 100:.1f} %, {f['thickness']:.1f} px"
                    for yaw, f in figures.items()
                )
                + f"; the drawing's line {drawn} pieces"
            )
        with tempfile.TemporaryDirectory(prefix="bench_views_") as tmp:
            out = Path(tmp) / "mirror.usda"
            texture_character(run / "fit.usdc", out, back="mirror", outline=False)
            qb, _, _ = measure(out, colour=ink)
            print(line(f"{run.name} (mirror baseline)", qb))
    return 0


if __name__ == "__main__":
    sys.exit(main())
