"""Benchmark: atlas + 2048 bake of the fitted bundled template and of a 20k-point mesh.

Run: python bench/bench_texture.py [--resolution 2048] [--repeat 3] [--no-plate]

Meshes: the bundled template (``sample_stages/template_humanoid.usda``, 16k points, 32k triangles)
fitted once to ``sample_stages/character.png`` with :func:`charanim_usd.layers.fit.fit_character` (its
``front_points``, its contour's mask and pixel-to-stage map: what ``charanim texture`` bakes), and a
20,484-point two-sphere mesh. Every phase is timed ``--repeat`` times and the best is printed, as
wall and CPU seconds, with the load average (the machine is shared). Same-run baselines: xatlas
with its default chart growing (``max_iterations=1``) vs the tuned default (0), the exact
nearest-texel gutter (``pad_factor=1``) vs the coarse one (2), PNG at OpenImageIO's default
compression vs level 1; the default texturing (strokes found and inpainted, the bake with back
and side colours, ``--back clean``) vs the plain projection. Front fidelity (``charanim_usd.texture.pipeline.front_fidelity`` on the 8-bit
texture) is printed for each atlas, so a faster option that costs quality shows. Both atlases
chart the front-facing faces at full density and the others at ``OTHER_SCALE``, in charts of
``SPLIT_CHART_FACES`` faces (as ``charanim texture`` does with its default ``--back clean``).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import pymeshlab

from charanim_usd.texture.atlas import build_atlas
from charanim_usd.texture.meshcheck import check_mesh
from charanim_usd.texture.bake import SIDE, bake_texture, depth_buffer, write_texture
from charanim_usd.texture.pipeline import OTHER_SCALE, SPLIT_CHART_FACES

ROOT = Path(__file__).resolve().parents[1]


def load():
    return os.getloadavg()[0]


def best_of(n, fn, *a, **k):
    """(result of the last call, best wall seconds, CPU seconds of that call)."""
    best = (np.inf, np.inf)
    out = None
    for _ in range(n):
        t, c = time.perf_counter(), time.process_time()
        out = fn(*a, **k)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if wall < best[0]:
            best = (wall, cpu)
    return out, best[0], best[1]


def line(label, wall, cpu, extra=""):
    print(f"  {label:<34s} {wall:6.2f} s wall {cpu:6.2f} s cpu   {extra}", flush=True)


def template_case():
    """The fitted bundled template: front points, faces, RGB image, mask, pixel-to-stage."""
    from charanim_usd.io.image import read_image
    from charanim_usd.layers.fit import fit_character
    from charanim_usd.usd.template import read_template

    tpl = read_template(ROOT / "sample_stages" / "template_humanoid.usda")
    image_path = ROOT / "sample_stages" / "character.png"
    res = fit_character(tpl, image_path)
    pixels, _ = read_image(image_path)
    image = np.ascontiguousarray(pixels[..., :3], dtype=np.float32)
    faces = np.concatenate([m.faces for m in tpl.meshes]) if len(tpl.meshes) == 1 else None
    if faces is None:
        offsets = np.cumsum([0] + [len(m.points) for m in tpl.meshes])
        faces = np.concatenate([m.faces + o for m, o in zip(tpl.meshes, offsets)])
    return (
        "fitted bundled template",
        res.front_points,
        faces.astype(np.int64),
        image,
        np.asarray(res.contour.mask, bool),
        res.contour.pixel_to_stage,
    )


def spheres_case():
    """~20k points: a squashed body sphere and a head sphere (10,242 points each), a test card."""
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=5)
    v = ms.current_mesh().vertex_matrix()
    f = ms.current_mesh().face_matrix().astype(np.int64)
    verts = np.vstack([v * [0.8, 1.0, 0.5], v * 0.45 + [0.0, 1.3, 0.1]])
    faces = np.vstack([f, f + len(v)])
    from scipy import ndimage

    yy, xx = np.mgrid[0:1024, 0:768]
    # a checker and ramps, anti-aliased like a drawing (a hard-edged checker cannot be resampled
    # to within 2/255 by any texture)
    image = np.stack([(xx // 20 + yy // 20) % 2, xx / 768, yy / 1024], -1).astype(np.float32)
    image = ndimage.gaussian_filter(image, (1.0, 1.0, 0)).astype(np.float32)
    h, w = image.shape[:2]
    s = 2.4 / (0.9 * h)
    p2s = np.array([[s, 0, 0], [0, -s, 0], [-w / 2 * s, (h / 2) * s + 0.35, 1]])
    mask = np.isfinite(depth_buffer(verts, faces, p2s, w, h))
    return "two spheres", verts, faces, image, mask, p2s


def fidelity(v, f, atlas, texture, image, mask, p2s):
    from charanim_usd.texture.pipeline import front_fidelity, written_values

    written = written_values(texture, "png")
    mae, count = front_fidelity(v, f, atlas.corner_st, written, image, mask, p2s)
    return np.round(mae * 255, 3), count


def run_case(case, r, n):
    name, v, f, image, mask, p2s = case
    print(
        f"\n{name}: {len(v)} points, {len(f)} triangles, image {image.shape[1]}x{image.shape[0]}, "
        f"texture {r}x{r}; load {load():.2f}"
    )
    rep, t_check, c_check = best_of(n, check_mesh, v, f)
    line("meshcheck", t_check, c_check, rep.summary()[:60])
    atl = {}
    normal = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    prio = dict(
        priority=normal[:, 2] > SIDE * np.linalg.norm(normal, axis=1),
        other_scale=OTHER_SCALE,
        chart_faces=SPLIT_CHART_FACES,
    )
    for label, it in (("xatlas max_iterations=1 (baseline)", 1), ("xatlas max_iterations=0", 0)):
        a, t, c = best_of(
            n,
            build_atlas,
            v,
            f,
            resolution=r,
            padding=8,
            skip_faces=rep.atlas_skip,
            max_iterations=it,
            **prio,
        )
        atl[it] = (a, t, c)
        line(label, t, c, f"{a.chart_count} charts, gap {a.gap_texels:.1f} texels")
    atlas, t_atlas, c_atlas = atl[0]
    bakes = {}
    for pf in (1, 2):
        b, t, c = best_of(
            n, bake_texture, v, f, atlas.st, atlas.st_indices, image, mask, p2s, resolution=r, pad_factor=pf
        )
        bakes[pf] = (b, t, c)
    bake, t_bake, c_bake = bakes[2]
    from charanim_usd.texture.strokes import find_strokes

    strokes, t_str, c_str = best_of(n, find_strokes, image, mask)
    line("strokes (outline, detail, fills)", t_str, c_str, f"outline found: {strokes.outline.present}")
    kw = dict(unseen=strokes.back, side=strokes.side, side_inset=strokes.side_inset)
    _, t_clean, c_clean = best_of(
        n, bake_texture, v, f, atlas.st, atlas.st_indices, strokes.front, mask, p2s, resolution=r, **kw
    )
    line("bake with back and side colours", t_clean, c_clean, "(the default --back clean)")
    for k, t in bake.timings.items():
        print(f"    bake {k:<30s} {t:6.2f} s wall")
    line(
        "bake, gutter exact (pad_factor=1)",
        bakes[1][1],
        bakes[1][2],
        f"pad {bakes[1][0].timings['pad']:.2f} s",
    )
    line(
        "bake (pad_factor=2)",
        t_bake,
        c_bake,
        f"covered {bake.covered.mean():.1%}, seen {bake.seen.sum() / bake.covered.sum():.1%}",
    )
    for it in (1, 0):
        a = atl[it][0]
        b = bakes[2][0] if it == 0 else bake_texture(v, f, a.st, a.st_indices, image, mask, p2s, resolution=r)
        mae, count = fidelity(v, f, a, b.texture, image, mask, p2s)
        print(
            f"  front MAE x255, max_iterations={it}, pad_factor=2: {mae} "
            f"({b.seen.sum() / count:.2f} seen texels per measured pixel)"
        )
    mae, _ = fidelity(v, f, atlas, bakes[1][0].texture, image, mask, p2s)
    print(f"  front MAE x255, max_iterations=0, pad_factor=1: {mae}")

    with tempfile.TemporaryDirectory() as tmp:
        _, t_def, c_def = best_of(
            1, write_texture, Path(tmp) / "def.png", bake.texture, compression_level=None
        )
        _, t_png, c_png = best_of(n, write_texture, Path(tmp) / "l1.png", bake.texture)
        _, t_exr, c_exr = best_of(1, write_texture, Path(tmp) / "t.exr", bake.texture)
        _, t_tx, c_tx = best_of(1, write_texture, Path(tmp) / "t.tx", bake.texture)
        sizes = {p.name: p.stat().st_size / 1e6 for p in Path(tmp).iterdir()}
    line("write PNG default level (baseline)", t_def, c_def, f"{sizes['def.png']:.1f} MB")
    line("write PNG level 1", t_png, c_png, f"{sizes['l1.png']:.1f} MB")
    line("write EXR half zip", t_exr, c_exr, f"{sizes['t.exr']:.1f} MB")
    line("write .tx (maketx, mip-mapped)", t_tx, c_tx, f"{sizes['t.tx']:.1f} MB")
    total = t_check + t_atlas + t_bake + t_png
    ctotal = c_check + c_atlas + c_bake + c_png
    base = t_check + atl[1][1] + bakes[1][1] + t_def
    default = t_check + t_atlas + t_str + t_clean + t_png
    print(
        f"  TOTAL of the default (--back clean): meshcheck + atlas + strokes + bake + PNG level 1: "
        f"{default:.2f} s wall, {c_check + c_atlas + c_str + c_clean + c_png:.2f} s cpu"
    )
    print(
        f"  TOTAL meshcheck + atlas + bake + PNG level 1: {total:.2f} s wall, {ctotal:.2f} s cpu "
        f"(xatlas {t_atlas / total:.0%}, rasterisation and shading {t_bake / total:.0%}, "
        f"I/O {t_png / total:.0%}, meshcheck {t_check / total:.0%}); "
        f"same run with the baselines (max_iterations=1, exact gutter, default PNG): {base:.2f} s; "
        f"load {load():.2f}"
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolution", type=int, default=2048)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-plate", action="store_true", help="skip the background plate figures")
    ap.add_argument(
        "--realdata",
        default=os.environ.get("CHARANIM_REALDATA", str(ROOT.parent / "shared" / "realdata")),
        help="for the plate figures: images/char1 (drawing on paper, with its mask)",
    )
    args = ap.parse_args()
    print(f"load average at start: {load():.2f} (2 cores shared: compare ratios within a run)")
    t = time.perf_counter()
    case = template_case()
    print(f"fit of the bundled template (setup, not timed below): {time.perf_counter() - t:.1f} s")
    run_case(case, args.resolution, args.repeat)
    run_case(spheres_case(), args.resolution, args.repeat)
    if not args.no_plate:
        plate_figures(case, Path(args.realdata) / "images" / "char1")


def plate_figures(case, char):
    """Background plate: push-pull vs biharmonic on the drawing's mask, and on holes in known paper."""
    from scipy import ndimage

    from charanim_usd.texture.plate import make_plate
    from charanim_usd.io.image import read_image

    if (char / "texture.png").is_file() and (char / "mask.png").is_file():
        image = read_image(char / "texture.png")[0][:, :, :3]
        mask = read_image(char / "mask.png")[0][:, :, 0] > 0.5
        src = char / "texture.png"
    else:  # the bundled drawing is alpha-cut: its "paper" is transparent black
        _, _, _, image, mask, _ = case
        src = "bundled character.png"
    h, w = mask.shape
    print(f"\nbackground plate, {src} ({w}x{h}); load {load():.2f}")
    yy, xx = np.mgrid[0:h, 0:w]
    for method in ("pushpull", "biharmonic"):
        _, t, c = best_of(1, make_plate, image, mask, method=method)
        errs = []
        for cx, cy, rad in ((40, 40, 25), (w - 45, 45, 30), (45, h - 45, 30), (w - 40, h - 40, 25)):
            hole = (xx - cx) ** 2 + (yy - cy) ** 2 <= rad**2
            if (hole & ndimage.binary_dilation(mask, iterations=10)).any():
                continue
            plate = make_plate(image, hole, dilate=0, method=method)
            errs.append(np.abs(plate[hole] - image[hole]).mean())
        err = np.mean(errs) * 255 if errs else float("nan")
        line(method, t, c, f"MAE {err:5.2f}/255 on {len(errs)} discs cut in known background")


if __name__ == "__main__":
    main()
