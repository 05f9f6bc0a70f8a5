"""Benchmark: atlas + 2048 bake of a 20k-point mesh, texture writers, background plate methods.

Run: /work/venv/bin/python bench/bench_texture.py [--resolution 2048] [--realdata PATH]
Prints each phase's time; same-run baselines: PNG at OpenImageIO's default compression vs level 1,
and push-pull vs biharmonic inpainting (time and error on a hole cut in known background).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pymeshlab
from scipy import ndimage

from charanim_usd.fit.atlas import build_atlas
from charanim_usd.fit.meshcheck import check_mesh
from charanim_usd.fit.plate import make_plate
from charanim_usd.fit.texture import bake_texture, depth_buffer, read_image, write_texture

ROOT = Path(__file__).resolve().parents[1]


def character_mesh():
    """~20k points: a squashed body sphere and a head sphere (10,242 points each)."""
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=5)
    v = ms.current_mesh().vertex_matrix()
    f = ms.current_mesh().face_matrix().astype(np.int64)
    body = v * [0.8, 1.0, 0.5]
    head = v * 0.45 + [0.0, 1.3, 0.1]
    return np.vstack([body, head]), np.vstack([f, f + len(v)])


def timed(fn, *a, **k):
    t = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolution", type=int, default=2048)
    ap.add_argument("--realdata", default=os.environ.get("CHARANIM_REALDATA",
                                                         str(ROOT.parent / "shared" / "realdata")))
    args = ap.parse_args()
    r = args.resolution
    v, f = character_mesh()
    print(f"mesh: {len(v)} points, {len(f)} triangles; texture {r}x{r}")

    char = Path(args.realdata) / "images" / "char1"
    if (char / "texture.png").is_file():
        image = read_image(char / "texture.png")[:, :, :3]
        mask = read_image(char / "mask.png")[:, :, 0] > 0.5
        print(f"image: {char / 'texture.png'} {image.shape[1]}x{image.shape[0]}")
    else:
        yy, xx = np.mgrid[0:600, 0:500]
        image = np.stack([(xx // 20 + yy // 20) % 2, xx / 500, yy / 600], -1).astype(np.float32)
        mask = None
    h, w = image.shape[:2]
    s = 2.4 / (0.9 * h)  # mesh height ~2.4 over 90% of the image height
    p2s = np.array([[s, 0, 0], [0, -s, 0], [-w / 2 * s, (h / 2) * s + 0.35, 1]])
    if mask is None:
        mask = np.isfinite(depth_buffer(v, f, p2s, w, h))

    rep, t_check = timed(check_mesh, v, f)
    print(f"meshcheck (pymeshlab)      {t_check:6.2f} s   {rep.summary()}")
    atlas, t_atlas = timed(build_atlas, v, f, resolution=r, padding=8, skip_faces=rep.atlas_skip)
    print(f"xatlas                     {t_atlas:6.2f} s   {atlas.chart_count} charts, "
          f"{len(atlas.st)} st values")
    bake, t_bake = timed(bake_texture, v, f, atlas.st, atlas.st_indices, image, mask, p2s, resolution=r)
    for k, t in bake.timings.items():
        print(f"  bake {k:<21s} {t:6.2f} s")
    print(f"bake total                 {t_bake:6.2f} s   covered {bake.covered.mean():.1%} of texels, "
          f"seen {bake.seen.sum() / bake.covered.sum():.1%} of covered")

    with tempfile.TemporaryDirectory() as tmp:
        _, t_png_def = timed(write_texture, Path(tmp) / "def.png", bake.texture, compression_level=None)
        _, t_png1 = timed(write_texture, Path(tmp) / "l1.png", bake.texture, compression_level=1)
        _, t_exr = timed(write_texture, Path(tmp) / "t.exr", bake.texture)
        _, t_tx = timed(write_texture, Path(tmp) / "t.tx", bake.texture)
        sizes = {n: (Path(tmp) / n).stat().st_size / 1e6 for n in ("def.png", "l1.png", "t.exr", "t.tx")}
    print(f"write PNG default level    {t_png_def:6.2f} s   {sizes['def.png']:.1f} MB  (baseline)")
    print(f"write PNG level 1          {t_png1:6.2f} s   {sizes['l1.png']:.1f} MB")
    print(f"write EXR half zip         {t_exr:6.2f} s   {sizes['t.exr']:.1f} MB")
    print(f"write .tx (maketx, mipmap) {t_tx:6.2f} s   {sizes['t.tx']:.1f} MB")
    total = t_check + t_atlas + t_bake + t_png1
    print(f"TOTAL meshcheck + atlas + bake + PNG level 1: {total:.2f} s "
          f"(xatlas {t_atlas / total:.0%}, bake {t_bake / total:.0%}, I/O {t_png1 / total:.0%})")

    # Plate: push-pull vs biharmonic, on the drawing's mask, and on holes cut in known background.
    print("\nbackground plate")
    for method in ("pushpull", "biharmonic"):
        _, t = timed(make_plate, image, mask, method=method)
        yy, xx = np.mgrid[0:h, 0:w]
        # Known background: the character's own mask shifted sideways into the paper where it fits.
        errs = []
        for cx, cy, rad in ((40, 40, 25), (w - 45, 45, 30), (45, h - 45, 30), (w - 40, h - 40, 25)):
            hole = (xx - cx) ** 2 + (yy - cy) ** 2 <= rad ** 2
            if (hole & ndimage.binary_dilation(mask, iterations=10)).any():
                continue
            plate = make_plate(image, hole, dilate=0, method=method)
            errs.append(np.abs(plate[hole] - image[hole]).mean())
        err = np.mean(errs) * 255 if errs else float("nan")
        print(f"  {method:<10s} {t:6.2f} s on the character's mask; MAE {err:5.2f}/255 on {len(errs)} "
              "discs cut in known background")


if __name__ == "__main__":
    main()
