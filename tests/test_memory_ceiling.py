"""The memory ceiling: 2 GiB for reading any input, raised per point of a template once it is checked.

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
limits.set_memory_ceiling(3 * 2**30)
out["explicit"] = limits.grant_memory(10**6)
out["explicit_soft"] = soft()
print(json.dumps(out))
"""


def test_the_default_ceiling_grows_with_the_largest_template_and_never_past_an_explicit_one():
    r = _child(_GRANTS)
    assert r["set"] == r["soft"] == 2 * GiB
    assert r["g1000"] == 2 * GiB + 1000 * 12 * KiB  # 12 KiB a point over the reading ceiling
    assert r["g500"] == r["after"] == r["g1000"]  # the largest work seen, not the sum of reads
    # an explicit ceiling only lowers (3 GiB is above the one in force: kept) and grants stop under it
    assert r["explicit"] == r["explicit_soft"] == r["g1000"]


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
out = {"before": fits(int(2.5 * 2**30)), "small": fits(2**30)}
limits.grant_memory(200_000)  # 2 GiB + 2.3 GiB
out["after"] = fits(int(2.5 * 2**30))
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
    assert r["soft"] == 2 * GiB + points * 12 * KiB
