"""``charanim edit``: correct a fit's correspondences in a browser, seeing the mesh follow while dragging.

:class:`~charanim_usd.edit.session.EditSession` is the editor as a Python object (slide, add, remove,
undo, redo, solve, refit, save); :mod:`charanim_usd.edit.server` serves it to one browser tab on
127.0.0.1; ``static/`` is the page (three.js vendored under ``static/vendor/three``).

The session's names are imported on first use, so that ``charanim edit`` serves the page and prints its
URL before the solver's modules are loaded.
"""

__all__ = ["EditSession", "LiveSolve", "edited_path"]


def __getattr__(name):
    if name in __all__:
        from charanim_usd.edit import session

        return getattr(session, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
