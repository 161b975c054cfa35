#!/usr/bin/env python3
"""Regenerates the README's demo figures from a run of the demo.

    python3 scripts/readme-figures.py            # builds (release) and runs the demo
    python3 scripts/readme-figures.py --bin B    # runs the 3dcrypt binary B instead

It runs `3dcrypt demo` with its defaults in a temporary directory, takes
the estimates the demo prints before its work ("pack: ...", "render: ..."),
its wall time, the machine's core count and the files it wrote, and
rewrites the README's paragraph between the markers

    <!-- demo figures: scripts/readme-figures.py -->
    <!-- /demo figures -->

It fails, changing nothing, if the demo writes a file this script cannot
describe (so that the README lists every file the demo writes), if the
demo's checks fail, or if the markers are missing. Standard library only;
needs cargo (or --bin).
"""
import argparse
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import textwrap
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
BEGIN = "<!-- demo figures: scripts/readme-figures.py -->"
END = "<!-- /demo figures -->"

# What each file at the top of the demo's directory is.
FILES = {
    "user.png": "what the image user decrypts",
    "reference.png": "the float reference",
    "difference.png": "|integer − float reference| ×16, where they differ",
    "public_view.png": "what the public cloud holds: the middle slice's colour ciphertexts, a byte each, noise",
    "private_view.png": "what the private cloud learns: each ray's opacity, in permuted order",
    "private_view_unpermuted.png": "the same opacities in pixel order, which takes the user's seed: for comparison",
    "classified.raw": "the classified volume, RGBA8",
    "summary.json": "the checks (`exact`: the decrypted image equals the integer reference bit for bit; `psnr_db`; `revoked_user_refused`), per-step `timings_s` and `bytes`",
}
# The parties' directories (their key and data files).
DIRS = {"kma", "public", "private", "users"}


def run_demo(binary):
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "demo-out"
        cmd = [binary] if binary else ["cargo", "run", "--release", "-q", "-p", "crypt3d-cli", "--"]
        cmd += ["demo", "--out", str(out), "--quiet"]
        t = time.monotonic()
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.monotonic() - t
        if p.returncode != 0:
            sys.exit(f"the demo failed:\n{p.stdout}\n{p.stderr}")
        text = p.stdout + p.stderr
        summary = json.loads((out / "summary.json").read_text())
        names = sorted(e.name for e in out.iterdir())
    if not (summary.get("exact") and summary.get("revoked_user_refused")):
        sys.exit(f"the demo's checks failed: {summary}")
    unknown = [n for n in names if n not in FILES and n not in DIRS]
    if unknown:
        sys.exit(f"the demo wrote files this script does not describe: {unknown}")
    lines = {}
    for key in ("pack", "render"):
        m = re.search(rf"^{key}: (.*)$", text, re.M)
        if not m:
            sys.exit(f"the demo printed no '{key}:' estimate:\n{text}")
        lines[key] = m.group(1).strip()
    compute = sum(summary.get("timings_s", {}).values())
    return lines, names, wall, compute


def paragraph(lines, names, wall, compute, build):
    files = ", ".join(f"`{n}` ({d})" for n, d in FILES.items() if n in names)
    cores = os.cpu_count() or 1
    text = (
        f"The demo writes everything into `./demo-out` (`--out DIR` to change): "
        f"{files}, and every party's key and data files in `kma/`, `public/`, "
        f"`private/` and `users/`. Before the work it prints what it will take "
        f"(`pack: {lines['pack']}`; `render: {lines['render']}`) and checks the "
        f"free disk space. The run took {wall:.0f} s of wall clock ({compute:.0f} s "
        f"in its steps) on a {cores}-core machine, {build}; "
        f"`python3 scripts/readme-figures.py` runs the demo again and rewrites "
        f"this paragraph."
    )
    return textwrap.fill(text, width=76, break_on_hyphens=False, break_long_words=False)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", help="the 3dcrypt binary to run (default: cargo run --release)")
    a = ap.parse_args()
    readme = README.read_text()
    if BEGIN not in readme or END not in readme:
        sys.exit(f"README.md has no {BEGIN} … {END} block")
    if a.bin is None or "/release/" in str(pathlib.Path(a.bin).resolve()):
        build = "release build"
    else:
        build = f"binary `{a.bin}` as given"
    new = paragraph(*run_demo(a.bin), build)
    head, rest = readme.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    README.write_text(f"{head}{BEGIN}\n{new}\n{END}{tail}")
    print(new)


if __name__ == "__main__":
    main()
