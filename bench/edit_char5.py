"""A scripted charanim edit session on the six-armed char5: can at most 8 drags fix its fit?

Fits the bundled template to ``$CHARANIM_REALDATA/images/char5`` (with its mask) automatically, opens
an :class:`~charanim_usd.edit.session.EditSession` on it, and makes up to ``--drags`` slides, each the
one that most improves the live figures (ARAP folds before repair, coarse IoU) among ``--candidates``
positions of every pair in its arc, as a user trying positions with the mouse would; then runs the full
fit of the edited pairs. Prints the automatic fit's figures (the baseline, same run) and the edited
fit's; the goal is 0 turned-over triangles and IoU >= 0.95.

With ``--verify N`` the N best slides by the live figures are each fitted in full and the one with the
fewest turned-over triangles after the fit's fold repair (then the best IoU) is kept, as a user looking
at the fit shown on release keeps the better of a few tries; a drag is still one slide.

Run: python bench/edit_char5.py [--drags 8] [--candidates 9] [--verify 0] [--save OUT.usda]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from charanim_usd.edit import EditSession
from charanim_usd.errors import CorrespondenceError
from charanim_usd.layers.fit import fit_character

ROOT = Path(__file__).resolve().parents[1]


def live_score(session) -> tuple[float, int, float]:
    """(objective, live folds, live coarse IoU) of the current pairs: fewer folds, higher IoU."""
    live = session.solve()
    iou, _ = session.figures.coarse_iou(live.xy)
    return live.folded.size / 1000.0 - 3.0 * iou, int(live.folded.size), iou


def ranked_slides(session, candidates: int) -> list:
    """Every tried slide (pair, u, live score), best live objective first."""
    c = session.pairs
    m = len(c.sil_pos)
    tried = []
    for k in range(m):
        lo, hi = c.contour_u[k - 1], c.contour_u[(k + 1) % m]
        span = (hi - lo) % 1.0 or 1.0
        for f in np.linspace(0.08, 0.92, candidates):
            u = float((lo + f * span) % 1.0)
            try:
                session.slide(k, u)
            except CorrespondenceError:
                continue
            tried.append((k, u, live_score(session)))
            session.undo()
    return sorted(tried, key=lambda t: t[2][0])


def fit_score(session) -> tuple[int, float]:
    """(turned-over triangles, -IoU) of the full fit of the current pairs (what release shows)."""
    result = session.refit()
    return int(result.flipped), -float(result.iou)


def best_slide(session, candidates: int, verify: int):
    """The slide (pair, u, live score, fit score) to make: the best live one, or with ``verify`` > 0
    the one among the ``verify`` best live ones whose full fit has the fewest folds (then best IoU),
    as a user who looks at the fit shown on release would keep the better of a few tries."""
    ranked = ranked_slides(session, candidates)
    if not verify:
        k, u, score = ranked[0]
        return k, u, score, None
    best = None
    for k, u, score in ranked[:verify]:
        session.slide(k, u)
        fit = fit_score(session)
        session.undo()
        if best is None or fit < best[3]:
            best = (k, u, score, fit)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drags", type=int, default=8)
    ap.add_argument("--candidates", type=int, default=9)
    ap.add_argument(
        "--verify",
        type=int,
        default=0,
        help="refit the N best live slides of each drag and keep the best fit",
    )
    ap.add_argument("--save", help="write the edited fit here")
    args = ap.parse_args()
    data = Path(os.environ.get("CHARANIM_REALDATA", ROOT.parent / "shared" / "realdata")) / "images" / "char5"
    template = ROOT / "sample_stages" / "template_humanoid.usda"
    with tempfile.TemporaryDirectory() as tmp:
        fitted = Path(tmp) / "char5.usda"
        t = time.perf_counter()
        auto = fit_character(
            template, data / "texture.png", fitted, mask=data / "mask.png", force=True, keep_poor_fit=True
        )
        print(
            f"automatic fit (baseline): IoU {auto.iou:.4f}, {auto.flipped} folds ({time.perf_counter() - t:.1f} s)"
        )
        session = EditSession(fitted)
        base = live_score(session)
        print(f"live figures: {base[1]} folds before repair, coarse IoU {base[2]:.4f}")
        t = time.perf_counter()
        current = fit_score(session) if args.verify else None
        for drag in range(1, args.drags + 1):
            k, u, score, fit = best_slide(session, args.candidates, args.verify)
            if (fit is None and score[0] >= live_score(session)[0]) or (fit is not None and fit >= current):
                print(f"drag {drag}: no slide improves the figures; stopping")
                break
            session.slide(k, u)
            current = fit
            shown = "" if fit is None else f"; fit {fit[0]} folds, IoU {-fit[1]:.4f}"
            print(
                f"drag {drag}: pair {k} ({session.pairs.names[k]}) to {u:.4f}: live {score[1]} folds, "
                f"IoU {score[2]:.4f}{shown}"
            )
        print(f"search {time.perf_counter() - t:.1f} s")
        t = time.perf_counter()
        result = session.refit()
        ok = result.flipped == 0 and result.iou >= 0.95
        print(
            f"edited fit: IoU {result.iou:.4f}, {result.flipped} folds ({time.perf_counter() - t:.1f} s); "
            f"goal (0 folds, IoU >= 0.95) {'met' if ok else 'NOT met'}"
        )
        if args.save:
            print(f"saved {session.save(args.save)}")


if __name__ == "__main__":
    main()
