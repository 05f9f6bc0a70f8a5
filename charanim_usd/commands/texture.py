"""``charanim texture FITTED.usd -o OUT.usd``: re-texture a fitted character from its drawing."""

from __future__ import annotations

import argparse


def add_parser(sub, parents):
    p = sub.add_parser(
        "texture",
        parents=parents,
        help="UV atlas, projected texture bake, UsdPreviewSurface material and backdrop for a fitted stage",
        description="Re-texture a stage written by 'charanim fit': a UV atlas of the fitted mesh (xatlas), "
        "the drawing baked onto it through the fit's pixel-to-stage map (its outline restored as an outline "
        "shell, a back of its own), a UsdPreviewSurface material, and the drawing's background (character removed, hole "
        "filled) on a card behind the character. Writes a new layer over FITTED, the texture and the "
        "plate next to it.",
        epilog="example: charanim texture fitted.usda -o textured.usda --resolution 2048 --report texture.json",
    )
    p.add_argument("fitted", help="fitted stage (written by 'charanim fit')")
    p.add_argument("-o", "--output", required=True, help="layer to write (.usda, .usdc, .usd)")
    p.add_argument("--resolution", type=int, default=2048, help="texture size in texels (default 2048)")
    p.add_argument(
        "--format",
        dest="fmt",
        choices=("png", "exr", "tx"),
        default="png",
        help="texture file format (default png; tx: tiled, mip-mapped)",
    )
    p.add_argument(
        "--back",
        nargs="+",
        metavar="MODE",
        default=["clean"],
        help="colour of surface the front does not see: clean (default: the drawing at the same x-y "
        "with its strokes and fine interior detail, eyes, mouth, buttons, inpainted and softened), "
        "mirror (the drawing itself), nearest (the nearest seen texel), or 'image FILE' (a drawing of "
        "the back, put on the front silhouette's box by the fit's contour similarity and warped onto "
        "the front silhouette by the two contours)",
    )
    p.add_argument(
        "--outline",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="remove the drawing's outline from the texture and restore it as an inverted-hull outline "
        "shell skinned like the character (default: when the drawing has an outline)",
    )
    p.add_argument(
        "--no-backdrop",
        dest="backdrop",
        action="store_false",
        help="leave out the background plate and its card",
    )
    p.add_argument("--skel-root", help="SkelRoot prim path, when the stage has several")
    p.add_argument("--report", metavar="JSON", help="write the figures as JSON")
    p.set_defaults(func=run)


def _back(values):
    """``--back`` values -> (mode, back image or None)."""
    from charanim_usd.errors import CharanimError

    if len(values) == 1 and values[0] in ("clean", "mirror", "nearest"):
        return values[0], None
    if len(values) == 2 and values[0] == "image":
        return "image", values[1]
    raise CharanimError(f"--back {' '.join(values)}: expected clean, mirror, nearest or 'image FILE'")


def run(args) -> int:
    from charanim_usd.layers.material import texture_character

    back, back_image = _back(args.back)
    result = texture_character(
        args.fitted,
        args.output,
        resolution=args.resolution,
        fmt=args.fmt,
        back=back,
        back_image=back_image,
        backdrop=args.backdrop,
        skel_root=args.skel_root,
        report=args.report,
        outline=args.outline,
    )
    if not args.quiet:
        mae = ", ".join(f"{v * 255:.2f}" for v in result.front_mae)
        print(
            f"{args.output}: {result.resolution}x{result.resolution} texture {result.texture_path.name}, "
            f"{result.chart_count} charts, seen {result.seen_fraction:.1%}, front MAE ({mae})/255, "
            f"{result.timings.get('total', 0.0):.2f} s"
        )
    return 0
