#!/usr/bin/env python3
"""Prints the README gallery (markdown) from docs/gallery/timings.jsonl."""
import json
import pathlib

root = pathlib.Path(__file__).resolve().parent.parent
rows = [json.loads(l) for l in (root / "docs/gallery/timings.jsonl").read_text().splitlines() if l.strip()]
names = {
    "brainsmall": "brainsmall.den (128×128×84 head MRI)",
    "kmeans": "KmeansTest_T1UCharRaw (128×128×62 T1 slab)",
    "ch2bet": "ch2bet (181×217×181 brain, `mri-brain`)",
    "ch2": "ch2 (181×217×181 Colin27 T1 head)",
}
print("| volume | image | decrypted (encrypted pipeline) | float reference | render | finish | decrypt | whole demo | exact |")
print("|---|---|---|---|---|---|---|---|---|")
order = {name: i for i, name in enumerate(names)}
rows.sort(key=lambda r: (order.get(r["volume"], 99), r["image"]))
for r in rows:
    v, n = r["volume"], r["image"]
    print(
        f"| {names.get(v, v)} | {n}² | ![{v} {n}², decrypted](docs/gallery/{v}-{n}.png) "
        f"| ![{v} {n}², float reference](docs/gallery/{v}-{n}-reference.png) "
        f"| {r['render_s']} s | {r['finish_s']} s | {r['decrypt_s']} s | {r['total_s']} s | {'yes' if r['exact'] else 'NO'} |"
    )
