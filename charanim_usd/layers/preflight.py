"""Everything ``charanim run`` and ``charanim batch`` can check before the first fit, checked first.

A bad BVH, an unmappable skeleton, a frame range that selects nothing, a texture resolution past its
limit or a template with an unusable up axis would otherwise fail after the fit and the bake
(seconds to minutes in). :func:`preflight_motions` reads every motion and maps it onto the
template's skeleton; :func:`preflight_inputs` reads the drawing's and the mask's headers and the
annotation, correspondence and joint map files; :func:`preflight_run` adds the options and the
output folder's guard: no input (nor any layer or asset the template composes) may live in the
output folder, which a run replaces as a whole, and the folder may not hold the current working
folder. :func:`preflight_jobs` does all of it for every character and motion of a batch manifest
before its first task.
"""

from __future__ import annotations

import os
from pathlib import Path

from charanim_usd.errors import CharanimError, RetargetError

__all__ = ["preflight_motions", "preflight_inputs", "preflight_run", "preflight_jobs", "check_options"]


def check_options(*, fps=None, resolution=None, verify_frames=None) -> None:
    """The options of a run that need no file: ``--fps``, ``--resolution``, ``--verify-frames``."""
    from charanim_usd.anim.pipeline import check_fps
    from charanim_usd.checks.verify import check_frames_spec
    from charanim_usd.layers.material import check_texture_resolution

    check_fps(fps)
    if resolution is not None:
        check_texture_resolution(resolution)
    if verify_frames is not None:
        check_frames_spec(verify_frames)


_TEMPLATES: dict = {}


def _template(path, skel_root):
    """The template read once per (file, modification time, SkelRoot) in this process."""
    from charanim_usd.usd.template import read_template

    try:
        key = (os.path.realpath(path), os.stat(path).st_mtime_ns, skel_root)
    except OSError:
        return read_template(path, skel_root=skel_root)
    if key not in _TEMPLATES:
        _TEMPLATES.clear()
        _TEMPLATES[key] = read_template(path, skel_root=skel_root)
    return _TEMPLATES[key]


def preflight_inputs(image=None, mask=None, annotations=None, correspondences=None) -> None:
    """Read what the fit reads first, cheaply: the image headers (size within the pixel limit, a
    format OpenImageIO reads, the mask of the drawing's size), the annotation file (made for an
    image of the drawing's size) and the correspondence file.

    Raises
    ------
    ImageError, AnnotationError, CorrespondenceError, CharanimError
        The first input that would fail the fit, named.
    """
    from charanim_usd.io.annotations import read_annotations
    from charanim_usd.io.correspondences import read_correspondence_pairs
    from charanim_usd.io.image import read_image_size

    sizes = [None if path is None else read_image_size(path) for path in (image, mask)]
    if None not in sizes and sizes[0] != sizes[1]:
        from charanim_usd.errors import ContourError

        (w, h), (mw, mh) = sizes
        raise ContourError(
            f"{mask}: the mask is {mw}x{mh} pixels but the image {image} is {w}x{h}: pass a mask of the same size"
        )
    if annotations is not None:
        ann = read_annotations(annotations)
        if sizes[0] is not None and (ann.width, ann.height) != sizes[0]:
            from charanim_usd.errors import CorrespondenceError

            raise CorrespondenceError(
                f"{annotations}: the annotations are for a {ann.width}x{ann.height} image but "
                f"{image} is {sizes[0][0]}x{sizes[0][1]}: give the annotations of this drawing"
            )
    if correspondences is not None:
        read_correspondence_pairs(correspondences)


def _read_motion(path, cache):
    from charanim_usd.anim.bvh import read_bvh

    if cache is None:
        return read_bvh(path)
    try:
        key = (os.path.realpath(path), os.stat(path).st_mtime_ns)
    except OSError:
        return read_bvh(path)
    if key not in cache:
        cache[key] = read_bvh(path)
    return cache[key]


def preflight_motions(
    template, motions, *, skel_root=None, map_file=None, frame_range=None, cache: dict | None = None
):
    """Read the template and every motion, and map each motion's joints onto the template's skeleton.

    Parameters
    ----------
    template : path-like
    motions : sequence of path-like
    skel_root, map_file, frame_range
        As for :func:`charanim_usd.layers.animation.animate_stage`.
    cache : dict, optional
        Motions already read, by (real path, modification time): a batch reads each file once.

    Returns
    -------
    charanim_usd.usd.template.Template

    Raises
    ------
    StageReadError, TemplateError, BVHParseError, RetargetError
        The first input that would fail the run, named.
    """
    from charanim_usd.anim.pipeline import motion_joint_map, parse_range, user_joint_map

    tpl = _template(template, skel_root)
    umap = user_joint_map(map_file)
    for path in motions:
        motion = _read_motion(path, cache)
        if motion.num_frames == 0:
            raise RetargetError(f"{path}: the motion has no frames")
        jm = motion_joint_map(
            motion, tpl, user_map=umap or None, map_path=str(map_file) if map_file else None, source_path=path
        )
        if not umap:
            _check_coverage(jm, path)
        if frame_range is not None:
            try:
                parse_range(frame_range, motion.num_frames)
            except RetargetError as exc:
                raise RetargetError(f"{path}: {exc}") from None
    return tpl


def _check_coverage(jm, path) -> None:
    """Refuse a joint map found by names and structure that leaves the body undriven: the target's
    hips unmapped, or fewer than half of its joints with a body role (a motion of another
    convention that neither its names nor its shape decide would play as a twisted rest pose)."""
    body = [t for t, role in jm.target_roles.items() if role]
    mapped = [t for t in body if t in jm.pairs]
    hips = [t for t in body if jm.target_roles[t] == "hips"]
    if (hips and hips[0] not in jm.pairs) or 2 * len(mapped) < len(body):
        missing = [jm.target_names[t] for t in body if t not in jm.pairs]
        raise RetargetError(
            f"{path}: maps {len(mapped)} of the target's {len(body)} body joints (none for "
            f"{', '.join(missing[:6])}{', ...' if len(missing) > 6 else ''}): the motion would play as a "
            "twisted rest pose; give a joint map file (--map), see `charanim retarget-map`"
        )


def preflight_run(
    template,
    motions,
    out_dir,
    inputs=(),
    *,
    root_name="character",
    skel_root=None,
    map_file=None,
    frame_range=None,
    fps=None,
    up="auto",
    resolution=None,
    verify_frames=None,
):
    """Every check of a run that needs no fit: options, the output folder's guard, motions and map.

    Raises
    ------
    CharanimError
        The first problem, naming the file or option.
    """
    from charanim_usd.io.guard import check_input_file, check_name, inside
    from charanim_usd.usd.guard import composed_files

    check_name(root_name, "--name")
    check_options(fps=fps, resolution=resolution, verify_frames=verify_frames)
    if up not in ("auto", "y", "z"):
        raise CharanimError(f"--up {up!r}: expected auto, y or z")
    out_dir = Path(out_dir)
    if inside(os.getcwd(), out_dir):
        raise CharanimError(
            f"{out_dir}: is (or holds) the current folder; a run replaces its output folder as a whole"
        )
    for path in [*inputs, *motions]:
        if path is not None:
            check_input_file(path)
    files = [*composed_files(template), *(p for p in inputs if p is not None), *motions]
    for path in files:
        if inside(path, out_dir):
            raise CharanimError(
                f"{path}: inputs must not live in the output folder {out_dir} (a run replaces it as a whole)"
            )
    image, mask, correspondences, annotations = (list(inputs) + [None] * 4)[:4]
    preflight_inputs(image, mask, annotations, correspondences)
    preflight_motions(template, motions, skel_root=skel_root, map_file=map_file, frame_range=frame_range)


def preflight_jobs(jobs, out_dir, name: str = "manifest", *, keep_going: bool = False) -> dict:
    """Check every character and motion of a batch before any task: options, input places, image
    headers, annotation and correspondence files, templates (up axis, units), motions (read and
    mapped onto their character's skeleton, the frame range applied).

    Parameters
    ----------
    jobs : sequence of charanim_usd.batch.manifest.CharacterJob
    out_dir : path-like
        The batch's output folder: no input may live in a character's folder.
    name : str
        The manifest's file, named in messages.
    keep_going : bool
        Return the drawings and motions that cannot be read (or mapped) instead of raising for the
        first one: the batch then fails those fit and animate tasks at once and runs the rest.

    Returns
    -------
    dict
        With ``keep_going``: ``(character, motion) -> message`` for each bad motion and
        ``(character, None) -> message`` for each character whose drawing, mask, annotation or
        correspondence file cannot be read; else empty.

    Raises
    ------
    ManifestError
        The first problem, naming the manifest, the character (and the motion) and the file: a bad
        option, an input inside a character's output folder or a template that cannot be read; unless
        ``keep_going``, also a drawing (header), annotation file or motion that cannot be read or mapped.
    """
    from charanim_usd.errors import ManifestError
    from charanim_usd.io.guard import inside
    from charanim_usd.io.image import read_image_size

    out_dir = Path(out_dir)
    problems, motions_read = {}, {}
    for job in jobs:
        try:
            check_options(resolution=job.options.get("resolution"))
            for path in (
                job.template,
                job.image,
                job.mask,
                job.back_image,
                job.annotations,
                job.correspondences,
            ):
                if path is not None and inside(path, out_dir / job.name):
                    raise CharanimError(
                        f"{path}: inputs must not live in the output folder {out_dir / job.name}"
                    )
            for motion in job.motions:
                check_options(
                    fps=motion.options.get("fps"), verify_frames=motion.options.get("verify_frames")
                )
            _template(job.template, job.skel_root)
        except CharanimError as exc:
            raise ManifestError(f"{name}: character {job.name!r}: {exc}") from None
        try:
            preflight_inputs(job.image, job.mask, job.annotations, job.correspondences)
            if job.back_image is not None:
                read_image_size(job.back_image)
        except CharanimError as exc:
            if not keep_going:
                raise ManifestError(f"{name}: character {job.name!r}: {exc}") from None
            problems[(job.name, None)] = str(exc)
        for motion in job.motions:
            opts = motion.options
            try:
                preflight_motions(
                    job.template,
                    [motion.path],
                    skel_root=job.skel_root,
                    map_file=opts.get("map_file"),
                    frame_range=opts.get("frame_range"),
                    cache=motions_read,
                )
            except CharanimError as exc:
                if not keep_going:
                    raise ManifestError(
                        f"{name}: character {job.name!r}, motion {motion.name!r}: {exc}"
                    ) from None
                problems[(job.name, motion.name)] = str(exc)
    return problems
