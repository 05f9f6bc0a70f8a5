"""``charanim edit``: correct a fit's correspondences in a browser, seeing the mesh follow while dragging.

:class:`~charanim_usd.edit.session.EditSession` is the editor as a Python object (slide, add, remove,
undo, redo, solve, refit, save); :mod:`charanim_usd.edit.server` serves it to one browser tab on
127.0.0.1; ``static/`` is the page (three.js vendored under ``static/vendor/three``).
"""

from charanim_usd.edit.session import EditSession, LiveSolve, edited_path

__all__ = ["EditSession", "LiveSolve", "edited_path"]
