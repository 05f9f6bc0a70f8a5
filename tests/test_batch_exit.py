"""The interpreter exits cleanly after the texture step ran in a non-main thread (as in a Dask worker).

pymeshlab's first import creates MeshLab's plugin Qt objects owned by the importing thread; when that
thread ends before the process, their destruction at exit writes into freed memory and glibc aborts
the exit (``malloc_consolidate(): unaligned fastbin chunk detected``, exit code 134).
:func:`charanim_usd.texture.meshcheck.import_pymeshlab` does the first import on a thread that lives as long
as the process. The reproduction runs in a fresh interpreter, so the first import is the thread's.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading

import numpy as np

SCRIPT = textwrap.dedent("""
    import sys, threading
    from charanim_usd.layers.fit import fit_character
    from charanim_usd.layers.material import texture_character

    samples, out = sys.argv[1], sys.argv[2]
    fit_character(f"{samples}/template_humanoid.usda", f"{samples}/character.png", f"{out}/fit.usdc",
                  contour_spacing=3.0)
    assert "pymeshlab" not in sys.modules, "the fit imported pymeshlab: the thread would not be first"
    errors = []

    def texture():
        try:
            texture_character(f"{out}/fit.usdc", f"{out}/material.usdc", resolution=64)
        except BaseException as exc:
            errors.append(repr(exc))

    t = threading.Thread(target=texture, name="like-a-dask-executor")
    t.start()
    t.join()
    keepers = [th.name for th in threading.enumerate() if th.name == "charanim-pymeshlab"]
    print("errors", errors, "keepers", keepers, flush=True)
    sys.exit(1 if errors else 0)
""")


def test_exit_code_zero_after_texture_in_a_thread(samples, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(samples), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "malloc" not in proc.stderr, proc.stderr[-2000:]
    assert proc.returncode == 0, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert "errors [] keepers ['charanim-pymeshlab']" in proc.stdout
    assert (tmp_path / "material.usdc").is_file() and (tmp_path / "material_texture.png").is_file()


def test_import_pymeshlab_from_a_thread_is_the_same_module_on_a_living_thread():
    from charanim_usd.texture.meshcheck import check_mesh, import_pymeshlab

    got = []
    t = threading.Thread(target=lambda: got.append(import_pymeshlab()))
    t.start()
    t.join()
    import pymeshlab

    assert got == [pymeshlab]
    assert import_pymeshlab() is pymeshlab
    # the module works from a thread: a tetrahedron is closed, one component, 6 edges, no boundary
    box = []
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    t = threading.Thread(target=lambda: box.append(check_mesh(v, f)))
    t.start()
    t.join()
    rep = box[0]
    assert (rep.boundary_edges, rep.connected_components, rep.non_manifold_edges) == (0, 1, 0)
