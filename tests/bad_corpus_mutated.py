"""The bad-input classes a campaign on mutated real files found the generated corpus lacked
(tests/bad_corpus.py builds them with the rest of the corpus)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from bad_corpus import Case, _manifest, _yaml, huge_png


def mutated_cases(w: Path) -> list:
    """Classes of bad input a campaign on mutated real files found the rest of the corpus lacked:
    re-encoded and padded BVH, a corrupt PNG header CRC, a mask of another size, devices and links
    as every kind of input, outputs at devices, procfs and over-long names, YAML tags and merge
    bombs, NaN in JSON, a UTF-16 manifest."""
    i, bad, out = w / "in", w / "bad", w / "out"
    t, img, bvh = str(i / "template_humanoid.usda"), str(i / "character.png"), str(i / "walk.bvh")
    walk = (i / "walk.bvh").read_text()
    motion = walk.index("MOTION")
    files = {
        "walk_utf16.bvh": walk.encode("utf-16"),
        "walk_nul_hierarchy.bvh": (walk[:motion] + "\0" * 64 + walk[motion:]).encode(),
        "walk_long_frame.bvh": (
            walk[:motion] + "MOTION\nFrames: 1\nFrame Time: 0.03\n" + "1 " * 1_000_000
        ).encode(),
        "walk_extra_joint.bvh": walk.replace(
            "JOINT",
            "JOINT extra\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
            "End Site\n{\nOFFSET 0 1 0\n}\n}\nJOINT",
            1,
        ).encode(),
    }
    png = (i / "character.png").read_bytes()
    files["ihdr_crc.png"] = png[:20] + bytes([png[20] ^ 0x55]) + png[21:]
    files["mask_other_size.png"] = huge_png(100, 80)
    for name, data in files.items():
        (bad / name).write_bytes(data)
    from charanim_usd.io.image import read_image, write_image

    jpeg = write_image(bad / "whole.jpg", read_image(i / "character.png")[0][..., :3]).read_bytes()
    (bad / "whole.jpg").unlink()
    for name in ("half_jpeg.jpg", "half_jpeg_named.png"):  # the reader fills in the rest, and says so
        (bad / name).write_bytes(jpeg[: len(jpeg) // 2])
    (bad / "annot_other.json").write_text('{"width": 508, "height": 602, "joints": {"neck": [250, 100]}}')
    loop = bad / "loop.usda"
    os.symlink(loop, loop)
    os.symlink(bad / "nowhere.bvh", bad / "dangling.bvh")
    cases = [
        Case(f"bvh-{n[5:-4]}", ("bvh2usd", str(bad / n), "-o", str(out / "m.usda")), n)
        for n in files
        if n.endswith(".bvh")
    ]
    cases += [
        Case(
            "image-ihdr_crc", ("fit", t, str(bad / "ihdr_crc.png"), "-o", str(out / "f.usda")), "ihdr_crc.png"
        ),
        Case(
            "mask-other_size",
            ("fit", t, img, "--mask", str(bad / "mask_other_size.png"), "-o", str(out / "f.usda")),
            "mask_other_size.png",
        ),
        Case("usd-symlink_loop", ("info", str(loop)), "loop.usda"),
        Case("cli-fit-o-png", ("fit", t, img, "-o", str(out / "f.png")), "f.png"),
        Case(
            "cli-annotations-other_image",
            ("fit", t, img, "--annotations", str(bad / "annot_other.json"), "-o", str(out / "f.usda")),
            "annot_other.json",
        ),  # fmt: skip
        Case("cli-texture-o-png", ("texture", str(i / "fit.usda"), "-o", str(out / "t.png")), "t.png"),
        Case("cli-animate-o-png", ("animate", t, bvh, "-o", str(out / "a.png")), "a.png"),
        Case(
            "image-half_jpeg",
            ("fit", t, str(bad / "half_jpeg.jpg"), "-o", str(out / "f.usda")),
            "half_jpeg.jpg",
        ),
        Case(
            "image-half_jpeg_named_png",
            ("fit", t, str(bad / "half_jpeg_named.png"), "-o", str(out / "f.usda")),
            "half_jpeg_named.png",
        ),
        Case(
            "bvh-dangling_link",
            ("bvh2usd", str(bad / "dangling.bvh"), "-o", str(out / "m.usda")),
            "dangling.bvh",
        ),
    ]
    for dev in ("/dev/urandom", "/dev/stdin"):
        tag = dev.rsplit("/", 1)[1]
        cases += [
            Case(f"cli-template-{tag}", ("fit", dev, img, "-o", str(out / "f.usda")), dev),
            Case(
                f"cli-annotations-{tag}",
                ("fit", t, img, "--annotations", dev, "-o", str(out / "f.usda")),
                dev,
            ),
            Case(
                f"cli-correspondences-{tag}",
                ("fit", t, img, "--correspondences", dev, "-o", str(out / "f.usda")),
                dev,
            ),
            Case(f"cli-map-{tag}", ("animate", t, bvh, "--map", dev, "-o", str(out / "a.usda")), dev),
            Case(f"cli-run-motion-{tag}", ("run", t, img, dev, "-o", str(out / "run")), dev),
        ]
    os.mkfifo(bad / "out_fifo.usda")
    for name, target in (("dev_null", "/dev/null"), ("fifo", str(bad / "out_fifo.usda")),
                         ("procfs", "/proc/self/status"), ("long_name", str(out / ("x" * 300 + ".usda")))):  # fmt: skip
        cases.append(Case(f"output-bvh2usd-{name}", ("bvh2usd", bvh, "-o", target), Path(target).name[:40]))
    texts = {
        "tag_timestamp.yaml": "version: 2001-12-14\ncharacters: []\n",
        "tag_binary.yaml": "version: !!binary aGVsbG8=\n",
        "bad_date.yaml": "version: 1\ncharacters: [{name: hero, image: 2001-13-45}]\n",
        "tag_set.yaml": "version: 1\ncharacters: !!set {a, b}\n",
        "merge_bomb.yaml": "a: &a {x: 1, y: 2}\nb: &b {<<: [*a, *a, *a, *a]}\nc: &c {<<: [*b, *b, *b, *b]}\nversion: 1\n",
        "huge_int.yaml": "version: 1" + "0" * 5000 + "\n",
        "nan.json": json.dumps(_manifest()).replace('"resolution": 64', '"resolution": NaN'),
    }
    for name, text in texts.items():
        (bad / name).write_text(text)
    (bad / "utf16.yaml").write_bytes(_yaml(_manifest()).encode("utf-16"))
    for name in [*texts, "utf16.yaml"]:
        cases.append(
            Case(
                f"manifest-{name}",
                ("batch", str(bad / name), "-o", str(out / "batch"), "--workers", "0"),
                name,
            )
        )
    return cases
