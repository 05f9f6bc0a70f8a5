"""A bounded mutation fuzzer of charanim's readers of untrusted input, run through the command line.

Each round takes one of the bundled sample files (BVH, PNG, USD text layer) or a small batch manifest,
mutates its bytes (cuts, flips, inserted tokens, duplicated or deleted spans, huge numbers), and runs
the command that reads it (``bvh2usd``, ``fit`` on a bad drawing's header, ``info``, ``batch``) in this
process through ``charanim_usd.cli.main``. A round is a *finding* when the command raises, prints an
error line that is not one line of at most 300 characters, reports an internal error ("a bug"), or
changes an input. Findings are written to the output folder with the arguments that produced them.

    python tools/fuzz_inputs.py --seconds 60 --seed 1 -o fuzz-out

Exit 0 without findings, 1 with. The time bound is checked between rounds (a round that hangs is a
finding of another kind: run with ``timeout``).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import random
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "sample_stages"
TOKENS = [
    b"{",
    b"}",
    b"JOINT",
    b"nan",
    b"1e999",
    b"-1",
    b"999999999999",
    b"\x00",
    b"\n",
    b"&a",
    b"*a",
    b"[",
    b"]",
]


def mutate(data: bytes, rng: random.Random) -> bytes:
    """One to three random edits of ``data``."""
    data = bytearray(data)
    for _ in range(rng.randint(1, 3)):
        k = rng.randrange(len(data) + 1)
        op = rng.choice(["cut", "flip", "insert", "delete", "dup", "number"])
        if op == "cut":
            del data[k:]
        elif op == "flip" and data:
            for i in range(k, min(len(data), k + rng.randint(1, 8))):
                data[i] ^= 1 << rng.randrange(8)
        elif op == "insert":
            data[k:k] = rng.choice(TOKENS)
        elif op == "delete":
            del data[k : k + rng.randint(1, 64)]
        elif op == "dup":
            data[k:k] = data[k : k + rng.randint(1, 256)] * rng.randint(1, 4)
        else:
            data[k:k] = str(rng.choice([10**15, -(10**9), 5e-324, 1e308])).encode()
    return bytes(data)


def _manifest() -> bytes:
    return (
        b"version: 1\ndefaults: {resolution: 64}\ntemplates: {h: template_humanoid.usda}\n"
        b"motions: [{name: walk, file: walk.bvh}]\ncharacters:\n- {name: hero, image: character.png, template: h}\n"
    )


def _targets(w: Path):
    """(name of the file to mutate, its original bytes, argv builder)."""
    out = w / "out"
    return [
        (
            "m.bvh",
            (SAMPLES / "walk.bvh").read_bytes(),
            lambda p: ["bvh2usd", str(p), "-o", str(out / "m.usda")],
        ),
        (
            "d.png",
            (SAMPLES / "character.png").read_bytes()[:4096],
            lambda p: ["fit", str(w / "template_humanoid.usda"), str(p), "-o", str(out / "f.usda")],
        ),
        ("s.usda", (SAMPLES / "template_humanoid.usda").read_bytes(), lambda p: ["info", str(p)]),
        ("b.yaml", _manifest(), lambda p: ["batch", str(p), "-o", str(out / "batch"), "--workers", "0"]),
    ]


def _hashes(folder: Path) -> dict:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in folder.iterdir()
        if p.is_file() and p.suffix in (".usda", ".usdc", ".png", ".bvh")
    }


def run_round(w: Path, name: str, data: bytes, argv_of, main) -> str | None:
    """Run one mutated input; the finding's description, or None."""
    path = w / name
    path.write_bytes(data)
    before = _hashes(w)
    before.pop(name, None)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main([*argv_of(path), "-q"])
    except BaseException as exc:
        return f"raised {type(exc).__name__}: {exc}"[:500]
    lines = [ln for ln in err.getvalue().splitlines() if ln.startswith("charanim: error")]
    after = _hashes(w)
    after.pop(name, None)
    if after != before:
        return "an input changed"
    if code not in (0, 1):
        return f"exit {code}"
    if code == 1 and (len(lines) != 1 or len(lines[0]) > 300):
        return f"{len(lines)} error lines: {err.getvalue()[:300]!r}"
    if code == 1 and "a bug" in lines[0]:
        return lines[0]
    return None


def main_fuzz(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="time budget (default 60)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-o", "--output", default="fuzz-out", help="folder for the findings")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from charanim_usd.cli import main

    rng = random.Random(args.seed)
    findings = []
    rounds = 0
    with tempfile.TemporaryDirectory() as tmp:
        w = Path(tmp)
        (w / "out").mkdir()
        for name in ("template_humanoid.usda", "template_humanoid.usdc", "character.png", "walk.bvh"):
            shutil.copy(SAMPLES / name, w / name)
        targets = _targets(w)
        clock = time.monotonic()
        while time.monotonic() - clock < args.seconds:
            name, original, argv_of = rng.choice(targets)
            data = mutate(original, rng)
            problem = run_round(w, name, data, argv_of, main)
            rounds += 1
            if problem:
                findings.append(
                    {"round": rounds, "file": name, "problem": problem, "bytes": data.hex()[:20000]}
                )
            for p in (w / "out").iterdir():  # a success's output would make the next round's "no output" moot
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    out = Path(args.output)
    if findings:
        out.mkdir(parents=True, exist_ok=True)
        (out / "findings.json").write_text(json.dumps(findings, indent=1) + "\n")
    print(f"{rounds} rounds in {args.seconds:g} s (seed {args.seed}): {len(findings)} finding(s)")
    for f in findings[:10]:
        print(f"  round {f['round']} {f['file']}: {f['problem'][:200]}")
    return 1 if findings else 0


if __name__ == "__main__":
    sys.exit(main_fuzz())
