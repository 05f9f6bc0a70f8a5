"""``fit_character``: the whole fit from files to a written stage, for pipeline scripts.

The steps themselves are array functions in :mod:`charanim_usd.fit` (see
:mod:`charanim_usd.fit.pipeline`); this module reads the inputs and writes the output.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from charanim_usd.io.atomic import atomic_write_text
from charanim_usd.errors import CharanimError, CorrespondenceError
from charanim_usd.fit.pipeline import FitResult, fit_template
from charanim_usd.usd.template import Template, read_template

__all__ = ["fit_character", "write_report", "LOW_IOU"]

#: Below this silhouette IoU a fit is reported with a warning.
LOW_IOU = 0.95

log = logging.getLogger(__name__)


def default_contour_spacing(image) -> float:
    """Contour spacing (pixels) that gives an image about 1024 pixels' worth of outline resolution."""
    from charanim_usd.io.image import read_image_size

    width, height = read_image_size(image)
    return max(1.0, max(width, height) / 1024.0)


def write_report(report: dict, path) -> Path:
    """Write a JSON report atomically."""
    return atomic_write_text(path, json.dumps(report, indent=2) + "\n")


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

    Returns
    -------
    FitResult

    Raises
    ------
    CharanimError
        Any bad input or failed step; the message names the file, prim or value.
    """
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
    if out is not None:
        out = Path(out)
        if not out.parent.resolve().is_dir():
            raise CharanimError(f"{out}: output folder {out.parent} does not exist")
        for src in (template if not isinstance(template, Template) else template.path, image, mask):
            if src is not None and Path(src).resolve() == out.resolve():
                raise CharanimError(f"{out}: refusing to overwrite an input file")
    tpl = template if isinstance(template, Template) else read_template(template, skel_root=skel_root)
    kwargs = {}
    if from_stage is not None:
        from charanim_usd.fit.correspondence import Correspondences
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
        kwargs.update(correspondences=corr, silhouette=sil)
    if correspondences is not None:
        kwargs["correspondence_file"] = correspondences
    if annotations is not None:
        from charanim_usd.fit.annotations import read_annotations

        kwargs["annotations"] = read_annotations(annotations)
    if contour_spacing is None:
        contour_spacing = default_contour_spacing(image)
    result = fit_template(
        tpl, image, mask=mask, pixel_to_stage=pixel_to_stage, contour_spacing=contour_spacing, **kwargs
    )
    if result.iou < LOW_IOU:
        log.warning(
            "%s: silhouette IoU %.3f is low: the drawing's outline differs from what the template can "
            "take (extra or missing limbs, props?); check the fit, or give --correspondences",
            image,
            result.iou,
        )
    if out is not None:
        from charanim_usd.usd.fit_prims import write_fit_stage

        write_fit_stage(result, out, flatten=flatten)
    if report is not None:
        write_report(result.report(), report)
    return result
