"""The memory ceiling: 1.75 GiB for reading any input, raised per point of a template once it is checked.

Every case runs in a fresh interpreter: a data-segment limit set in the test process would bind the
rest of the suite.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from pxr import Usd, UsdGeom, UsdSkel

GiB = 2**30
BASE = 7 * 2**28  # the default ceiling, 1.75 GiB
KiB = 2**10


def _child(code: str, **env) -> dict:
    """Run ``code`` in a fresh interpreter with no CHARANIM_MAX_MEMORY (unless given); its last
    stdout line is JSON."""
    base = {k: v for k, v in os.environ.items() if not k.startswith(("CHARANIM_MAX", "CHARANIM_MEMORY"))}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env={**base, **env}, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.splitlines()[-1])


_GRANTS = """
import json, resource
from charanim_usd import limits
soft = lambda: resource.getrlimit(resource.RLIMIT_DATA)[0]
out = {"set": limits.set_memory_ceiling()}
out["soft"] = soft()
out["g1000"] = limits.grant_memory(1000)
out["g500"] = limits.grant_memory(500)
out["after"] = soft()
out["pixels"] = limits.grant_memory(pixels=10**6)
limits.set_memory_ceiling(3 * 2**30)
out["explicit"] = limits.grant_memory(10**6)
out["explicit_soft"] = soft()
print(json.dumps(out))
"""


def test_the_default_ceiling_grows_with_the_largest_template_and_never_past_an_explicit_one():
    r = _child(_GRANTS)
    assert r["set"] == r["soft"] == BASE
    assert r["g1000"] == BASE + 1000 * 12 * KiB  # 12 KiB a point over the reading ceiling
    assert r["g500"] == r["after"] == r["g1000"]  # the largest work seen, not the sum of reads
    assert r["pixels"] == r["g1000"] + 10**6 * 96  # 96 bytes a drawing pixel, on top
    # an explicit ceiling only lowers (3 GiB is above the one in force: kept) and grants stop under it
    assert r["explicit"] == r["explicit_soft"] == r["pixels"]


def test_an_environment_ceiling_is_never_raised():
    r = _child(_GRANTS, CHARANIM_MAX_MEMORY="1G")
    assert r["set"] == r["soft"] == r["g1000"] == r["after"] == GiB


_ALLOC = """
import json, numpy as np
from charanim_usd import limits
limits.set_memory_ceiling()
def fits(nbytes):
    try:
        a = np.ones(nbytes // 8)
    except MemoryError:
        return False
    del a
    return True
out = {"before": fits(2 * 2**30), "small": fits(2**30)}
limits.grant_memory(200_000)  # 1.75 GiB + 2.3 GiB
out["after"] = fits(3 * 2**30)
print(json.dumps(out))
"""


def test_an_allocation_past_the_ceiling_fails_inside_the_process_until_a_template_earns_it():
    r = _child(_ALLOC)
    assert r == {"before": False, "small": True, "after": True}


_READ = """
import json, resource, sys
from charanim_usd import limits
from charanim_usd.usd.skinning import read_skinning
limits.set_memory_ceiling()
read_skinning(sys.argv[1] if len(sys.argv) > 1 else {path!r})
print(json.dumps({{"soft": resource.getrlimit(resource.RLIMIT_DATA)[0]}}))
"""


@pytest.mark.parametrize("name", ["bundled", "CesiumMan"])
def test_reading_a_template_grants_its_skinned_points(name, samples, request):
    if name == "bundled":
        path = samples / "template_humanoid.usda"
    else:
        path = request.getfixturevalue("realdata") / "rigs" / "CesiumMan.usdz"
    stage = Usd.Stage.Open(str(path))
    # the skinned points counted through pxr alone: meshes with joint influences under a SkelRoot
    points = sum(
        len(UsdGeom.Mesh(p).GetPointsAttr().Get() or [])
        for p in stage.Traverse()
        if p.IsA(UsdGeom.Mesh) and UsdSkel.BindingAPI(p).GetJointIndicesAttr().HasAuthoredValue()
    )
    assert points > 1000
    r = _child(_READ.format(path=str(path)))
    assert r["soft"] == BASE + points * 12 * KiB


_WORST = """
import json, resource
import numpy as np
from pxr import Usd, UsdGeom, UsdSkel
import OpenImageIO, scipy.sparse.linalg
from charanim_usd import limits
limits.set_memory_ceiling()
keep = []
try:
    while True:  # what a reader over-allocating for a hostile file does, 16 MiB at a time, touched
        keep.append(np.ones(2**21))
except MemoryError:
    pass
print(json.dumps({"peak": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, "held": 16 * 2**20 * len(keep)}))
"""


def test_whatever_a_bad_input_allocates_the_process_stays_under_2_gb():
    """The issue's bound (peak resident memory <= 2 GB for any bad input under the default limits),
    for the worst a reader can do: allocate until the ceiling stops it, with pxr, OpenImageIO and
    scipy loaded."""
    r = _child(_WORST)
    assert 1.2 * GiB < r["held"] <= BASE  # it got close to the ceiling, and no further
    assert r["peak"] <= 2e9


_PLATE = """
import json, numpy as np
import OpenImageIO
from charanim_usd import limits
from charanim_usd.texture.plate import pushpull_fill
img = np.full((2000, 2000, 3), 0.5, dtype=np.float32)
hole = np.zeros((2000, 2000), bool)
hole[500:1500, 500:1500] = True
status = open("/proc/self/status").read().split("VmData:")[1]
used = int(status.split()[0]) * 1024  # the data segment so far, which the ceiling counts
limits.set_memory_ceiling(used + 3 * img.nbytes)  # room for the RGBA copy, not for the pyramid
try:
    pushpull_fill(img, hole)
    print(json.dumps({"raised": False}))
except MemoryError:
    print(json.dumps({"raised": True}))
"""


def test_the_backdrop_fill_past_the_ceiling_is_a_memory_error_not_a_crash():
    """OpenImageIO's push-pull fails with a RuntimeError when an allocation is refused, or dies of
    SIGFPE (a 16 MP drawing under 1.5G): the fill probes its room first, so the command ends with
    its one out-of-memory line (a crash would fail ``_child``)."""
    assert _child(_PLATE) == {"raised": True}
