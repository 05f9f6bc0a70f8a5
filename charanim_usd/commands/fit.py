"""``charanim fit TEMPLATE IMAGE -o OUT.usd``: fit a template's shape and skeleton to a drawing."""

from __future__ import annotations

from charanim_usd.commands.gate_options import add_gate_arguments, gate_levels


def add_parser(sub, parents):
    p = sub.add_parser(
        "fit",
        parents=parents,
        help="fit a UsdSkel template's shape and skeleton to a character image",
        description="Fit the template's shape and skeleton to the character in the image (contour, "
        "silhouette, correspondences, arc-length placement, ARAP, skeleton and thickness refit) and "
        "write the result, with its intermediate data as charanim prims, as a new stage over the template.",
        epilog="example: charanim fit sample_stages/template_humanoid.usda sample_stages/character.png "
        "-o fitted.usda --report fit.json",
    )
    p.add_argument("template", help="UsdSkel-rigged template (.usd, .usda, .usdc, .usdz)")
    p.add_argument("image", help="character image (PNG, JPEG, TIFF, EXR)")
    p.add_argument("-o", "--output", required=True, help="fitted stage to write (.usda, .usdc, .usd)")
    p.add_argument("--skel-root", help="SkelRoot prim path, when the template has several")
    p.add_argument("--mask", help="silhouette mask image (0 = background)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--correspondences", metavar="JSON", help="correspondence file (see README)")
    src.add_argument(
        "--from-stage", metavar="STAGE", help="reuse the (edited) correspondences of a fitted stage"
    )
    src.add_argument("--annotations", metavar="FILE", help="2D joint annotations (char_cfg.yaml or JSON)")
    p.add_argument(
        "--contour-spacing",
        type=float,
        help="contour sample spacing in pixels (default: 1, or long side / 1024 for bigger images)",
    )
    p.add_argument("--flatten", action="store_true", help="write one self-contained layer")
    p.add_argument("--report", metavar="JSON", help="write the fit's figures as JSON")
    add_gate_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from charanim_usd.layers.fit import fit_character

    result = fit_character(
        args.template,
        args.image,
        args.output,
        skel_root=args.skel_root,
        mask=args.mask,
        correspondences=args.correspondences,
        from_stage=args.from_stage,
        annotations=args.annotations,
        contour_spacing=args.contour_spacing,
        flatten=args.flatten,
        report=args.report,
        gate=gate_levels(args),
        keep_poor_fit=args.keep_poor_fit,
        force=args.force,
    )
    if not args.quiet:
        print(
            f"{args.output}: silhouette IoU {result.iou:.4f}, {len(result.correspondences.sil_pos)} "
            f"correspondences ({result.parameters['correspondenceSource']}), "
            f"{len(result.silhouette)} silhouette vertices, {result.flipped} flipped triangles, "
            f"quality {result.quality['verdict']}, {sum(result.timings.values()):.2f} s"
        )
    return 0
