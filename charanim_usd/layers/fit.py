"""``fit_character``: the whole fit from files to a written stage, for pipeline scripts.

The steps themselves are array functions in :mod:`charanim_usd.fit` (see
:mod:`charanim_usd.fit.pipeline`); this module reads the input files (:mod:`charanim_usd.io`,
:mod:`charanim_usd.usd`), runs the fit on their arrays and writes the fitted layer and the report.
"""

from __future__ import annotations

import logging
from pathlib import Path

from charanim_usd.errors import CharanimError, CorrespondenceError
from charanim_usd.fit.contour import Contour, extract_contour
from charanim_usd.fit.correspondence import Correspondences
from charanim_usd.fit.pipeline import FitResult, fit_template
from charanim_usd.io.annotations import read_annotations
from charanim_usd.io.correspondences import read_correspondence_pairs
from charanim_usd.io.guard import check_input_file
from charanim_usd.io.image import read_image, read_image_size, read_mask
from charanim_usd.io.report import write_report
from charanim_usd.usd.guard import guard_stage_outputs
from charanim_usd.usd.stage import check_layer_name
from charanim_usd.usd.template import Template, read_template

__all__ = ["fit_character", "read_contour", "write_report", "default_contour_spacing", "judge_fit"]

log = logging.getLogger(__name__)


def contour_spacing_for(width: int, height: int) -> float:
    """Contour spacing (pixels) that gives an image of ``width`` x ``height`` pixels about 1024 pixels'
    worth of outline resolution."""
    return max(1.0, max(width, height) / 1024.0)


def default_contour_spacing(image) -> float:
    """:func:`contour_spacing_for` the size of an image file (read from its header)."""
    return contour_spacing_for(*read_image_size(image, working=True))


def read_contour(image, *, mask=None, **options) -> Contour:
    """The contour loop C of an image file (:func:`charanim_usd.fit.contour.extract_contour` on its pixels).

    Parameters
    ----------
    image : path-like
        The character drawing.
    mask : path-like, optional
        A silhouette mask image of the same size.
    **options
        ``template_bbox``, ``pixel_to_stage``, ``n_points``, ``spacing``, ``smooth_sigma``,
        ``max_border_fraction`` of :func:`~charanim_usd.fit.contour.extract_contour`.

    Raises
    ------
    ImageError
        The image or mask cannot be read.
    ContourError
        As :func:`~charanim_usd.fit.contour.extract_contour`.
    """
    pixels, info = read_image(image)
    soft = None if mask is None else read_mask(mask)
    return extract_contour(pixels, info, mask=soft, mask_path=mask, **options)


def _check_inputs(template, image, out, mask, correspondences, from_stage, annotations, report=None):
    """Refuse more than one correspondence source, a missing output folder, or an output (the stage or
    the report) that is an input or a file any input stage composes."""
    given = [
        name
        for name, v in (
            ("correspondences", correspondences),
            ("from_stage", from_stage),
            ("annotations", annotations),
        )
        if v is not None
    ]
    if len(given) > 1:
        raise CharanimError(
            f"give at most one of --correspondences, --from-stage, --annotations (got {', '.join(given)})"
        )
    for path, what in ((image, "image"), (mask, "mask"), (correspondences, "correspondence"),
                       (annotations, "annotation")):  # fmt: skip
        if path is not None:
            check_input_file(path, what)
    # a bad image, or a mask of another size, fails from its header, before the template is read
    from charanim_usd.layers.preflight import preflight_inputs

    preflight_inputs(image, mask, annotations)
    # an output that is an input is named as such first: the worst of the mistakes an -o can be
    template_file = template.path if isinstance(template, Template) else template
    guard_stage_outputs(
        [("-o", out), ("--report", report)],
        inputs=[image, mask, correspondences, annotations],
        stages=[template_file, from_stage],
    )
    if out is not None:
        check_layer_name(out)
    if out is not None and not out.parent.resolve().is_dir():
        raise CharanimError(f"{out}: output folder {out.parent} does not exist")


def _to_working_pixels(kwargs: dict, scale: int) -> None:
    """Divide the pixel positions files give (annotation joints, ``contour_px`` pairs) by the
    drawing's working scale (:func:`charanim_usd.io.image.working_scale`; 1: nothing to do)."""
    if scale == 1:
        return
    import dataclasses

    ann = kwargs.get("annotations")
    if ann is not None:
        joints = {k: (x / scale, y / scale) for k, (x, y) in ann.joints.items()}
        kwargs["annotations"] = dataclasses.replace(
            ann, width=ann.width // scale, height=ann.height // scale, joints=joints
        )
    pairs = kwargs.get("correspondence_pairs")
    if pairs:
        kwargs["correspondence_pairs"] = [
            {**p, "contour_px": [float(v) / scale for v in p["contour_px"]]}
            if isinstance(p, dict)
            and isinstance(p.get("contour_px"), (list, tuple))
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p["contour_px"])
            else p
            for p in pairs
        ]


def _stage_correspondences(from_stage, tpl: Template, skel_root) -> dict:
    """The correspondences, silhouette loop and pose a fitted stage stores, checked against the
    template (keyword arguments of :func:`~charanim_usd.fit.pipeline.fit_template`)."""
    from charanim_usd.usd.fit_inputs import read_fit_inputs
    from charanim_usd.usd.fit_prims import read_fit_prims

    data = read_fit_prims(from_stage, skel_root=skel_root or tpl.skel_root_path)
    n_points = sum(len(m.points) for m in tpl.meshes)
    sil = data["silhouette"]
    if len(sil) == 0 or sil.min() < 0 or sil.max() >= n_points:
        raise CorrespondenceError(
            f"{from_stage}: the CharanimSilhouette loop indexes vertices outside the template's {n_points} points"
        )
    corr = Correspondences(data["sil_pos"], data["contour_u"], data["source"], data["names"])
    try:
        corr.validate(len(sil))
    except CorrespondenceError as exc:
        raise CorrespondenceError(f"{from_stage}: {exc}") from None
    parameters = read_fit_inputs(from_stage, skel_root=skel_root or tpl.skel_root_path).parameters
    angles = parameters.get("poseStartAngles")
    return {
        "correspondences": corr,
        "silhouette": sil,
        "pose_angles": angles or None,
        "extra_parts": parameters.get("extraParts") or None,
    }


def fit_character(
    template,
    image,
    out=None,
    *,
    skel_root=None,
    mask=None,
    pixel_to_stage=None,
    correspondences=None,
    from_stage=None,
    annotations=None,
    contour_spacing: float | None = None,
    flatten: bool = False,
    report=None,
    gate=None,
    keep_poor_fit: bool = False,
    force: bool = False,
) -> FitResult:
    """Fit a template to a character image and (optionally) write the fitted stage.

    Parameters
    ----------
    template : path-like or Template
        A UsdSkel-rigged template stage, or one already read.
    image : path-like
        The character drawing.
    out : path-like, optional
        Where to write the fitted stage (``.usda``, ``.usdc``, ``.usd``); nothing is written when None.
    skel_root : str, optional
        The template's SkelRoot prim path, when the stage has several.
    mask : path-like, optional
        Silhouette mask image.
    pixel_to_stage : ndarray, shape (3, 3), optional
        A pixel-to-front-view similarity to use instead of the automatic one.
    correspondences : path-like, optional
        A correspondence JSON file.
    from_stage : path-like, optional
        A stage a previous fit wrote (possibly edited): its CharanimCorrespondences and silhouette
        loop are used.
    annotations : path-like, optional
        2D joint annotations (AnimatedDrawings ``char_cfg.yaml`` or the JSON equivalent).
    contour_spacing : float, optional
        Contour sample spacing in pixels; by default 1 pixel for images up to 1024 pixels on their
        long side, and proportionally more above (a 4032-pixel photo is sampled every 4 pixels), so
        the contour has about as many samples whatever the image's resolution.
    flatten : bool
        Write one self-contained layer instead of opinions over the template.
    report : path-like, optional
        Write the fit's figures as JSON.
    gate : dict of str -> Threshold, optional
        Levels of the quality gate (:func:`charanim_usd.checks.quality.parse_gate`); the defaults
        otherwise.
    keep_poor_fit : bool
        Write a fit the gate fails (its verdict recorded on the stage) instead of raising.
    force : bool
        Fit a drawing whose silhouette is plainly another kind of figure than the template
        (:func:`charanim_usd.fit.structure.check_structure`).

    Returns
    -------
    FitResult

    Raises
    ------
    PoorFitError
        The quality gate failed the fit (nothing is written), unless ``keep_poor_fit``.
    CharanimError
        Any bad input or failed step; the message names the file, prim or value.
    """
    out = None if out is None else Path(out)
    _check_inputs(template, image, out, mask, correspondences, from_stage, annotations, report)
    tpl = template if isinstance(template, Template) else read_template(template, skel_root=skel_root)
    # the fit's skeleton and thickness refits take each point's weights as a partition of unity
    tpl = tpl.normalized()
    pixels, info = read_image(image)
    kwargs = {}
    if mask is not None:
        kwargs.update(mask=read_mask(mask), mask_path=mask)
    if from_stage is not None:
        kwargs.update(_stage_correspondences(from_stage, tpl, skel_root))
    if correspondences is not None:
        kwargs.update(
            correspondence_pairs=read_correspondence_pairs(correspondences),
            correspondence_file=Path(correspondences),
        )
    if annotations is not None:
        kwargs["annotations"] = read_annotations(annotations)
    _to_working_pixels(kwargs, info.scale)
    if contour_spacing is None:
        contour_spacing = contour_spacing_for(info.width, info.height)
    result = fit_template(
        tpl,
        pixels,
        info,
        pixel_to_stage=pixel_to_stage,
        contour_spacing=contour_spacing,
        force=force,
        **kwargs,
    )
    judge_fit(result, image, gate=gate, keep_poor_fit=keep_poor_fit, annotations=kwargs.get("annotations"))
    if out is not None:
        from charanim_usd.usd.fit_prims import write_fit_stage

        write_fit_stage(result, out, flatten=flatten)
    if report is not None:
        write_report(result.report(), report)
    return result


def judge_fit(result: FitResult, image, *, gate=None, keep_poor_fit: bool = False, annotations=None):
    """Run the quality gate on a fit: set ``result.quality``, log one line naming the worst figure,
    and raise :class:`PoorFitError` on ``fail`` unless ``keep_poor_fit``.

    Returns
    -------
    Quality
    """
    from charanim_usd.checks.gate import enforce, fit_quality

    quality = fit_quality(result, gate, annotations=annotations)
    result.quality = enforce(quality, image, keep_poor_fit)
    return quality
