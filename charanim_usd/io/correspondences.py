"""Correspondence files: the silhouette/contour pairs a user gives as JSON.

Correspondence file (JSON, UTF-8)
---------------------------------
::

    {"version": 1,
     "pairs": [
        {"silhouette": 12, "contour": 0.25, "name": "head_top"},
        {"silhouette": 40, "contour_index": 370, "name": "screen_left_hand"},
        {"silhouette": 77, "contour_px": [312.5, 580.0]},
        ...]}

- ``silhouette``: integer position in the silhouette loop S (0 .. n-1).
- exactly one of ``contour`` (normalized arc-length parameter on C in [0, 1), measured from contour
  point 0 in the loop's direction), ``contour_index`` (integer index of one of the contour's points) or
  ``contour_px`` (pixel position ``[x, y]`` in the image, snapped to the nearest contour point).
- ``name`` (optional): landmark name, e.g. one of :data:`charanim_usd.fit.landmarks.LANDMARK_ORDER`.
- ``source`` (optional, default ``"user"``): ``"user"``, ``"annotation"`` or ``"auto"``.

The pairs must be cyclically increasing on both loops (see
:meth:`charanim_usd.fit.correspondence.Correspondences.validate`). :func:`save_correspondences_json`
always writes ``contour`` parameters.
"""

from __future__ import annotations

import json
from pathlib import Path

from charanim_usd.errors import CharanimError, CorrespondenceError
from charanim_usd.fit.correspondence import Correspondences, correspondence_pairs, correspondences_from_pairs
from charanim_usd.io.atomic import atomic_write_text

__all__ = [
    "read_correspondence_pairs",
    "write_correspondence_pairs",
    "load_correspondences_json",
    "save_correspondences_json",
]


def read_correspondence_pairs(path) -> list:
    """The ``pairs`` list of a correspondence file (format in the module docstring), unchecked.

    Raises
    ------
    CorrespondenceError
        Missing or unreadable file, invalid JSON (with its line), no ``pairs`` list, or a version
        other than 1.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CorrespondenceError(
            f"{p}: cannot read correspondence file ({exc.__class__.__name__}: {exc})"
        ) from None
    from charanim_usd.io.safeload import loads_json

    doc = loads_json(text, str(p), CorrespondenceError)
    if not isinstance(doc, dict) or not isinstance(doc.get("pairs"), list):
        raise CorrespondenceError(f"{p}: expected an object with a 'pairs' list")
    if doc.get("version", 1) != 1:
        raise CorrespondenceError(
            f"{p}: unsupported version {doc.get('version')!r} (this reader knows version 1)"
        )
    return doc["pairs"]


def write_correspondence_pairs(path, pairs: list) -> Path:
    """Write pair objects as a version-1 correspondence file, atomically.

    Raises
    ------
    CorrespondenceError
        The destination folder does not exist or cannot be written.
    """
    p = Path(path)
    text = json.dumps({"version": 1, "pairs": pairs}, indent=1) + "\n"
    try:
        atomic_write_text(p, text)
    except (OSError, CharanimError) as exc:
        raise CorrespondenceError(f"{p}: cannot write ({getattr(exc, 'strerror', None) or exc})") from None
    return p


def load_correspondences_json(path, contour_points_px, n_sil: int) -> Correspondences:
    """Read a correspondence file against a contour.

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file.
    contour_points_px : (N, 2) array_like of float
        The contour loop's points in image pixels (see
        :func:`charanim_usd.fit.correspondence.correspondences_from_pairs`).
    n_sil : int
        Number of vertices of the silhouette loop.

    Returns
    -------
    Correspondences
        In file order, validated.

    Raises
    ------
    CorrespondenceError
        As :func:`read_correspondence_pairs` and
        :func:`~charanim_usd.fit.correspondence.correspondences_from_pairs`; the message names the file.
    """
    pairs = read_correspondence_pairs(path)
    return correspondences_from_pairs(pairs, contour_points_px, n_sil, where=str(Path(path)))


def save_correspondences_json(path, corr: Correspondences) -> Path:
    """Write correspondences as a version-1 file (``contour`` parameters), atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Destination; written to a temporary file in the same folder, then renamed into place.
    corr : Correspondences

    Returns
    -------
    pathlib.Path
        The written path.

    Raises
    ------
    CorrespondenceError
        The destination folder does not exist or cannot be written.
    """
    return write_correspondence_pairs(path, correspondence_pairs(corr))
