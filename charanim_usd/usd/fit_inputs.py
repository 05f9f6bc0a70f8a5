"""What a fitted stage says about how it was made: its template, drawing, mask and fit options.

``charanim edit`` starts from a fitted stage alone; :func:`read_fit_inputs` reads the provenance the fit
wrote (``CharanimFitAPI`` on the SkelRoot and the ``CharanimContour`` prim) and resolves its asset paths
against the layer that authored them, so that the editor can refit exactly as ``charanim fit`` would.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from charanim_usd.errors import CorrespondenceError
from charanim_usd.schemas import tokens as tk
from charanim_usd.usd.stage import open_stage

__all__ = ["FitInputs", "read_fit_inputs", "stored_parameters", "stored_pose_angles"]


@dataclass
class FitInputs:
    """The inputs of the fit that wrote a stage.

    Attributes
    ----------
    stage : pathlib.Path
        The fitted stage.
    fit_layer : pathlib.Path
        The layer that holds the fit's opinions (the stage itself, or the ``fit.usd*`` a
        ``charanim run`` root stage sublayers).
    skel_root : str
        The fitted SkelRoot's prim path.
    template, image : pathlib.Path
        The template stage and the drawing (absolute).
    mask : pathlib.Path or None
        The silhouette mask file, when the fit was given one.
    parameters : dict
        The fit's recorded options (``CharanimFitAPI`` parameters).
    pixel_to_stage : (3, 3) ndarray or None
        The pixel-to-front-view similarity, when the user gave it (the automatic one is recomputed).
    """

    stage: Path
    fit_layer: Path
    skel_root: str
    template: Path
    image: Path
    mask: Path | None
    parameters: dict
    pixel_to_stage: np.ndarray | None


def _asset(attr) -> Path | None:
    """The resolved file of an asset-valued attribute (or its authored path made absolute)."""
    value = attr.Get() if attr else None
    if value is None or not value.path:
        return None
    if value.resolvedPath:
        return Path(value.resolvedPath)
    for spec in attr.GetPropertyStack():
        if spec.layer.realPath:
            return (Path(spec.layer.realPath).parent / value.path).resolve()
    return Path(value.path).resolve()


def read_fit_inputs(stage_path, skel_root=None) -> FitInputs:
    """Read the provenance of a fitted stage.

    Parameters
    ----------
    stage_path : path-like
        A stage ``charanim fit`` (or ``charanim run``) wrote.
    skel_root : str, optional
        The SkelRoot, when the stage has several fitted ones.

    Returns
    -------
    FitInputs

    Raises
    ------
    StageReadError
        The stage cannot be opened.
    CorrespondenceError
        No (or several) fitted SkelRoots, or the fit's template or image is not recorded or missing.
    """
    from pxr import Usd

    stage = open_stage(stage_path, "fitted stage")
    roots = [p for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.HasAPI(tk.FIT_API)]
    if skel_root:
        roots = [p for p in roots if str(p.GetPath()) == str(skel_root)]
    if len(roots) != 1:
        found = ", ".join(str(p.GetPath()) for p in roots) or "none"
        raise CorrespondenceError(
            f"{stage_path}: expected one SkelRoot with {tk.FIT_API} (a fitted stage), found {found}"
            + ("; choose one with --skel-root" if len(roots) > 1 else "")
        )
    root = roots[0]
    template = _asset(root.GetAttribute(tk.FIT_TEMPLATE))
    image = _asset(root.GetAttribute(tk.FIT_IMAGE))
    for what, path in (("template", template), ("image", image)):
        if path is None or not path.is_file():
            raise CorrespondenceError(
                f"{stage_path}: {root.GetPath()}: the fit's {what} ({path or 'not recorded'}) is not a file"
            )
    try:
        parameters = json.loads(root.GetAttribute(tk.FIT_PARAMETERS).Get() or "{}")
    except json.JSONDecodeError as exc:
        raise CorrespondenceError(f"{stage_path}: {root.GetPath()}: {tk.FIT_PARAMETERS}: {exc}") from None
    contours = [p for p in Usd.PrimRange(root) if p.GetTypeName() == tk.CONTOUR]
    mask = pixel_to_stage = None
    if contours:
        mask = _asset(contours[0].GetAttribute(tk.MASK_FILE))
        if parameters.get("userPixelToStage"):
            value = contours[0].GetAttribute(tk.PIXEL_TO_STAGE).Get()
            pixel_to_stage = None if value is None else np.array(value, dtype=np.float64).reshape(3, 3)
    stack = root.GetAttribute(tk.FIT_TEMPLATE).GetPropertyStack()
    fit_layer = Path(stack[0].layer.realPath) if stack and stack[0].layer.realPath else Path(stage_path)
    return FitInputs(
        stage=Path(stage_path),
        fit_layer=fit_layer,
        skel_root=str(root.GetPath()),
        template=template,
        image=image,
        mask=mask,
        parameters=parameters,
        pixel_to_stage=pixel_to_stage,
    )


def stored_parameters(root) -> dict:
    """A fitted SkelRoot prim's ``charanim:fit:parameters`` as a dict ({} when absent or not JSON)."""
    attr = root.GetAttribute(tk.FIT_PARAMETERS) if root else None
    try:
        params = json.loads((attr.Get() if attr else None) or "{}")
    except ValueError:
        return {}
    return params if isinstance(params, dict) else {}


def stored_pose_angles(root, key: str = "poseAngles") -> dict:
    """The ``poseAngles`` of a fitted SkelRoot prim's ``charanim:fit:parameters`` (joint name ->
    degrees of the fitted skeleton's front-plane pose, :mod:`charanim_usd.fit.posing`; ``key=
    "poseStartAngles"``: the pose the fit started from); {} when the fit was not posed or the
    parameters are not readable JSON."""
    attr = root.GetAttribute(tk.FIT_PARAMETERS) if root else None
    try:
        params = json.loads((attr.Get() if attr else None) or "{}")
    except ValueError:
        return {}
    angles = params.get(key) if isinstance(params, dict) else None
    if angles is None and key != "poseAngles" and isinstance(params, dict):
        angles = params.get("poseAngles")
    return angles if isinstance(angles, dict) else {}
