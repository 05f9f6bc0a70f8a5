"""``charanim run TEMPLATE IMAGE MOTION.bvh [MORE.bvh ...] -o OUTDIR``: every step in one go."""

from __future__ import annotations

from charanim_usd.commands.gate_options import add_gate_arguments, gate_levels


def add_run_options(p) -> None:
    """Options shared by ``charanim run`` and ``charanim demo``: they reach every step."""
    p.add_argument("--name", default="character", help="file stem of the root stage (default character)")
    p.add_argument("--format", choices=["usda", "usdc", "usdz"], default="usda", help="root stage format")
    p.add_argument(
        "--reference-template",
        action="store_true",
        help="sublayer the template where it is (relative path) instead of copying it into OUTDIR/template/",
    )
    fit = p.add_argument_group("fit")
    fit.add_argument("--mask", help="silhouette mask image")
    src = fit.add_mutually_exclusive_group()
    src.add_argument("--correspondences", metavar="JSON", help="correspondence file")
    src.add_argument("--annotations", metavar="FILE", help="2D joint annotations (char_cfg.yaml or JSON)")
    fit.add_argument("--skel-root", help="SkelRoot prim path, when the template has several")
    fit.add_argument(
        "--contour-spacing",
        type=float,
        help="contour sample spacing in pixels (default: 1, or long side / 1024 for bigger images)",
    )
    tex = p.add_argument_group("texture")
    tex.add_argument("--resolution", type=int, default=2048, help="texture size in texels (default 2048)")
    tex.add_argument("--texture-format", choices=["png", "exr", "tx"], default="png")
    tex.add_argument("--no-backdrop", action="store_true", help="leave out the background plate card")
    tex.add_argument(
        "--back",
        choices=["clean", "mirror", "nearest"],
        default="clean",
        help="colour of unseen surface (see 'charanim texture --help')",
    )
    tex.add_argument(
        "--back-image",
        metavar="FILE",
        help="a drawing of the back: the colour of unseen surface (texture's '--back image FILE')",
    )
    anim = p.add_argument_group("animation")
    anim.add_argument("--map", dest="map_file", metavar="FILE", help="joint map file (JSON or YAML)")
    anim.add_argument("--in-place", action="store_true", help="remove horizontal root travel")
    anim.add_argument("--range", dest="frame_range", metavar="A:B", help="frames of each motion to keep")
    anim.add_argument("--fps", type=float, help="resample the motions to this rate")
    anim.add_argument("--up", choices=["auto", "y", "z"], default="auto", help="up axis of the BVH files")
    chk = p.add_argument_group("verification")
    chk.add_argument("--verify-frames", default="all", help="frames to verify: all, A:B or N (default all)")
    chk.add_argument(
        "--tolerance", type=float, default=1e-5, help="skinning tolerance, fraction of the height"
    )
    chk.add_argument("--no-preview", action="store_true", help="do not render preview.png")
    add_gate_arguments(chk)


def add_parser(sub, parents):
    p = sub.add_parser(
        "run",
        parents=parents,
        help="fit, texture, animate and verify in one go into an output folder",
        description="Run every step: contour, silhouette, correspondences, fit, texture, backdrop, "
        "animation and verification, writing each step's layer, a root stage, the texture, a report "
        "and a preview into OUTDIR. A run that fails leaves nothing half-written.",
        epilog="example: charanim run sample_stages/template_humanoid.usda sample_stages/character.png "
        "sample_stages/walk.bvh -o out/",
    )
    p.add_argument("template", help="UsdSkel-rigged template")
    p.add_argument("image", help="character image")
    p.add_argument("motions", nargs="+", metavar="MOTION.bvh", help="BVH motion(s)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    add_run_options(p)
    p.set_defaults(func=run)


def run_from_args(args, template, image, motions, out_dir) -> int:
    from charanim_usd.layers.run import run_pipeline

    result = run_pipeline(
        template,
        image,
        motions,
        out_dir,
        root_name=args.name,
        fmt=args.format,
        mask=args.mask,
        correspondences=args.correspondences,
        annotations=args.annotations,
        skel_root=args.skel_root,
        contour_spacing=args.contour_spacing,
        resolution=args.resolution,
        texture_format=args.texture_format,
        backdrop=not args.no_backdrop,
        back="image" if args.back_image else args.back,
        back_image=args.back_image,
        map_file=args.map_file,
        in_place=args.in_place,
        frame_range=args.frame_range,
        fps=args.fps,
        up=args.up,
        verify_frames=args.verify_frames,
        tolerance=args.tolerance,
        preview=not args.no_preview,
        gate=gate_levels(args),
        keep_poor_fit=args.keep_poor_fit,
        force=args.force,
        reference_template=args.reference_template,
    )
    if not args.quiet:
        fit = result.report["fit"]
        tex = result.report["texture"]
        print(
            f"{result.root}: quality {result.report['quality']['verdict']}, "
            f"silhouette IoU {fit['silhouetteIoU']:.4f}, texture front error "
            f"{max(tex['frontFidelityMAE255']):.2f}/255, skinning within "
            f"{result.report['verify'].get('max_relative', 0.0):.1e} of the height; "
            f'open it with: PXR_PLUGINPATH_NAME="$(charanim plugin-path)" usdview {result.root}'
        )
    return 0


def run(args) -> int:
    return run_from_args(args, args.template, args.image, args.motions, args.output)
