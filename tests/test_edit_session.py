"""charanim edit's Python API (EditSession): the edits, the live solve, refusals, undo/redo and Save."""

from __future__ import annotations

import numpy as np
import pytest
from edit_support import IMAGE, TEMPLATE, fit_bundled, folder_state, mesh_points

from charanim_usd.errors import CharanimError, CorrespondenceError
from charanim_usd.fit.arclength import arc_length_parameters
from charanim_usd.usd.fit_prims import read_fit_prims


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    return fit_bundled(tmp_path_factory.mktemp("edit_session"))


@pytest.fixture
def session(fitted):
    from charanim_usd.edit import EditSession

    return EditSession(fitted)


def _state(session):
    c = session.pairs
    return c.sil_pos.tolist(), c.contour_u.tolist(), c.source.tolist(), session.version


def test_opens_with_the_stored_pairs_and_loop(session, fitted):
    stored = read_fit_prims(fitted)
    order = np.argsort(stored["sil_pos"])
    assert session.pairs.sil_pos.tolist() == stored["sil_pos"][order].tolist()
    assert session.pairs.contour_u.tolist() == stored["contour_u"][order].tolist()
    assert np.array_equal(session.loop, stored["silhouette"])
    # the session's contour is the one the fit wrote (same extraction, same spacing)
    assert np.allclose(session.contour.points_px, stored["contour_points_px"], atol=1e-4)
    assert session.inputs.template.resolve() == TEMPLATE.resolve()
    assert session.inputs.image.resolve() == IMAGE.resolve()


def test_live_solve_pins_the_silhouette_on_the_contour(session):
    live = session.solve()
    targets = session.targets()
    assert live.xy.shape == (len(session.front), 2)
    assert np.abs(live.xy[session.loop] - targets).max() < 1e-9
    # the pairs' silhouette vertices sit on the contour at their parameters
    c = session.pairs
    u = arc_length_parameters(session.contour.points)
    k = np.searchsorted(u, c.contour_u[0])
    near = session.contour.points[max(k - 1, 0) : k + 2]
    assert np.min(np.hypot(*(near - targets[c.sil_pos[0]]).T)) < np.ptp(session.front[:, 1]) * 2e-3


def test_a_slide_moves_only_its_two_arcs_and_the_mesh(session):
    before_t, before_xy = session.targets(), session.solve().xy
    c = session.pairs
    k, m, n = 3, len(c.sil_pos), len(session.loop)
    lo, hi = int(c.sil_pos[k - 1]), int(c.sil_pos[(k + 1) % m])
    u = (c.contour_u[k] + 0.3 * ((c.contour_u[(k + 1) % m] - c.contour_u[k]) % 1.0)) % 1.0
    session.slide(k, u)
    after_t, after_xy = session.targets(), session.solve().xy
    moved = np.flatnonzero(np.hypot(*(after_t - before_t).T) > 1e-12)
    inside = np.arange(lo + 1, hi) if lo < hi else np.r_[lo + 1 : n, 0:hi]
    assert set(moved) <= set(inside) and c.sil_pos[k] in moved
    assert session.pairs.source[k] == "user" and session.pairs.contour_u[k] == u
    assert np.abs(after_xy - before_xy).max() > 1e-3 * np.ptp(session.front[:, 1])


@pytest.mark.parametrize(
    "edit",
    [
        lambda s: s.slide(3, s.pairs.contour_u[5]),  # past a neighbour
        lambda s: s.slide(3, 1.0),
        lambda s: s.slide(3, float("nan")),
        lambda s: s.slide(99, 0.5),
        lambda s: s.slide(True, 0.5),
        lambda s: s.slide(3, "0.5"),
        lambda s: s.add(0.5, silhouette=int(s.pairs.sil_pos[2])),  # a silhouette position already paired
        lambda s: s.add(-0.1),
        lambda s: s.remove(-1),
    ],
)
def test_refused_edits_change_nothing(session, edit):
    before = _state(session)
    with pytest.raises(CorrespondenceError, match="nothing changed"):
        edit(session)
    assert _state(session) == before and not session.can_undo


def test_undo_and_redo_step_over_whole_drags(session):
    start = _state(session)
    u0 = float(session.pairs.contour_u[4])
    span = (session.pairs.contour_u[5] - u0) % 1.0
    for j in range(1, 6):  # one drag: five slides, one undo step
        session.slide(4, (u0 + j * span / 10) % 1.0, merge_key=7)
    dragged = _state(session)
    session.slide(4, (u0 + span / 2) % 1.0)  # its own step
    assert session.undo() and _state(session)[:3] == dragged[:3]
    assert session.undo() and _state(session)[:3] == start[:3]
    assert not session.undo()
    assert session.redo() and session.redo() and not session.redo()
    assert session.pairs.contour_u[4] == (u0 + span / 2) % 1.0


def test_add_then_remove_gives_the_pairs_back(session):
    start = _state(session)
    c = session.pairs
    u = float((c.contour_u[6] + 0.5 * ((c.contour_u[7] - c.contour_u[6]) % 1.0)) % 1.0)
    k = session.add(u, name="extra")
    added = session.pairs
    assert len(added.sil_pos) == len(c.sil_pos) + 1 and added.contour_u[k] == u
    assert added.source[k] == "user" and c.sil_pos[6] < added.sil_pos[k] < c.sil_pos[7]
    session.remove(k)
    assert _state(session)[:3] == start[:3]


def test_save_writes_beside_the_input_and_fit_from_stage_reproduces_it(session, fitted):
    from charanim_usd.cli import main

    folder = fitted.parent
    before = folder_state(folder)
    template_bytes = TEMPLATE.read_bytes()
    c = session.pairs
    session.slide(2, float((c.contour_u[2] + 0.002) % 1.0))
    saved = session.save()
    assert saved == folder / "fitted_edit.usda"
    after = folder_state(folder)
    assert {k: v for k, v in after.items() if k != saved.name} == before  # the input is untouched
    assert TEMPLATE.read_bytes() == template_bytes
    stored = read_fit_prims(saved)
    assert "user" in stored["source"]
    assert np.float32(session.pairs.contour_u[2]) in stored["contour_u"].astype(np.float32)
    again = folder / "again.usda"
    assert main(["fit", "-q", str(TEMPLATE), str(IMAGE), "--from-stage", str(saved), "-o", str(again)]) == 0
    a, b = mesh_points(saved), mesh_points(again)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    # and the saved points are those of the session's refit, judged by the quality gate as a fit is
    result = session.refit()
    figures = session.fit_figures(result)
    assert figures["verdict"] == "pass" and figures["folds"] == 0 and figures["iou"] > 0.98
    assert figures["gate"]["turnedOver"]["value"] == 0 and "longestEdge" in figures["gate"]
    from pxr import Usd

    from charanim_usd.schemas import tokens as tk

    stage = Usd.Stage.Open(str(saved))
    assert stage.GetPrimAtPath(session.inputs.skel_root).GetAttribute(tk.FIT_VERDICT).Get() == "pass"
    assert np.allclose(np.concatenate(list(a.values())), np.concatenate(result.points_bind), atol=1e-5)


def test_save_refuses_to_overwrite_an_input(session, fitted):
    before = folder_state(fitted.parent)
    for out in (fitted, TEMPLATE, IMAGE):
        with pytest.raises(CharanimError, match="refusing to overwrite"):
            session.save(out)
    assert folder_state(fitted.parent) == before


def test_in_place_replaces_the_fit_layer(tmp_path):
    from charanim_usd.edit import EditSession

    fitted = fit_bundled(tmp_path)
    session = EditSession(fitted)
    c = session.pairs
    session.slide(1, float((c.contour_u[1] + 0.003) % 1.0))
    assert session.save(in_place=True) == fitted
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fitted.usda"]
    assert np.float32(session.pairs.contour_u[1]) in read_fit_prims(fitted)["contour_u"].astype(np.float32)


def test_a_root_stage_over_the_fit_layer_saves_beside_the_fit_layer(fitted, tmp_path):
    """As in a ``charanim run`` folder: the stage opened sublayers the fit layer; Save (and --in-place)
    concern the fit layer, never the root."""
    from charanim_usd.edit import EditSession

    root = fitted.parent / "character_root.usda"
    root.write_text(f"#usda 1.0\n(\n    subLayers = [@./{fitted.name}@]\n)\n")
    session = EditSession(root)
    assert session.inputs.fit_layer.resolve() == fitted.resolve()
    assert session.inputs.stage == root
    c = session.pairs
    session.slide(5, float((c.contour_u[5] + 0.001) % 1.0))
    root_bytes = root.read_bytes()
    with pytest.raises(CharanimError, match="refusing to overwrite"):
        session.save(root)
    saved = session.save(tmp_path / "other.usda")
    assert saved.is_file() and root.read_bytes() == root_bytes
    root.unlink()


def test_a_session_factored_in_the_background_solves_the_same(session, fitted):
    from charanim_usd.edit import EditSession

    later = EditSession(fitted, background=True)
    # the inputs are there at once (the page draws them); the solve waits for the factorization
    assert np.array_equal(later.loop, session.loop) and later.pair_list() == session.pair_list()
    live = later.solve()
    assert later.ready and later.deformer is not None and "factor" in later.timings
    np.testing.assert_array_equal(live.xy, session.solve().xy)
    assert later.solve() is live  # solved once per edit: the figures reuse it
    later.slide(3, session.pairs.contour_u[3])
    assert later.solve() is not live


def test_the_live_fold_check_counts_what_the_fit_counts(session):
    from charanim_usd.edit.figures import FRONT_REL
    from charanim_usd.fit.foldover import folded

    k = 3
    c = session.pairs
    session.slide(k, float((c.contour_u[k] + 0.4 * ((c.contour_u[k + 1] - c.contour_u[k]) % 1.0)) % 1.0))
    live = session.solve()
    expected = np.flatnonzero(folded(session.front[:, :2], live.xy, session.faces, FRONT_REL))
    assert live.folded.size > 0  # the bundled fit's ARAP solve before fold repair turns some over
    np.testing.assert_array_equal(live.folded, expected)
