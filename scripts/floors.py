#!/usr/bin/env python3
"""The floor of each per-voxel step at 2048-bit n (BENCHMARKS.md, "The
floor of each step"): each step's count of modular squarings and products,
from its algorithm, times what one costs on this machine.

    python3 scripts/floors.py --mul 7.62 --sqr 6.20 --mul-p 1.97 --sqr-p 1.73 \
        [--bench BENCH.json ...] [--threads 2]

--mul/--sqr: one Montgomery product/squaring modulo the 4096-bit n², µs
(criterion: `cargo bench -p crypt3d-core --bench primitives --
"n2048/(Montgomery|63)"`, the squaring the 63-squarings row less two
products, ÷ 63); --mul-p/--sqr-p: the same modulo a 2048-bit p² (the
n1024 rows). --bench: `3dcrypt bench --layout per-voxel --modulus-bits
2048 --ingest direct --json` outputs (their medians are today's figures,
times --threads for core-µs). Only the Python standard library.
"""

import argparse
import json
import random
import statistics

N_BITS = 2048
R_BITS = N_BITS - 2  # full profile: r of |n| − 2 bits
USER_SHARE = N_BITS - 1  # annihilating split's user share
SERVER_SHARE = 2 * N_BITS  # annihilating split's server share
P_BITS = N_BITS // 2  # the trapdoor's exponent p − 1
SAMPLES_PER_PIXEL = 52  # the paper's view: 3.4 M samples, 256² pixels
Q = 8  # weight bits: trilinear weights of 3q = 24 bits


def openssl_window(bits):
    """BN_window_bits_for_ctime_exponent_size."""
    return 6 if bits > 937 else 5 if bits > 306 else 4 if bits > 89 else 3


def fixed_window_power(bits, window):
    """Squarings and products of a fixed-window power: a table of 2^w
    entries, then w squarings and one product a window."""
    return bits, (1 << window) + -(-bits // window)


def straus(weights):
    """Squarings and products of crypto-core's `straus_joint` (multiexp.rs)
    for 8 bases: two groups of four, each group's subset products built on
    first use, one squaring per bit below the top, one product per group
    whose bits are not all zero; the conversions folded into one product
    (the prepared form, `Params::product_factor`)."""
    top = max(w.bit_length() for w in weights)
    if top == 0:
        return 0, 0
    groups = [weights[:4], weights[4:]]
    have = [{1, 2, 4, 8}, {1, 2, 4, 8}]
    sqr = mul = 0
    started = False

    def entry(g, idx):
        nonlocal mul
        if idx in have[g]:
            return
        entry(g, idx ^ (idx & -idx))
        mul += 1
        have[g].add(idx)

    for bit in range(top - 1, -1, -1):
        if started:
            sqr += 1
        for g, grp in enumerate(groups):
            idx = sum(((k >> bit) & 1) << i for i, k in enumerate(grp))
            if idx == 0:
                continue
            entry(g, idx)
            if started:
                mul += 1
            started = True
    return sqr, mul + 1


def corner_weights(t):
    one = 1 << Q
    w = [[one - x, x] for x in t]
    return [w[0][k & 1] * w[1][(k >> 1) & 1] * w[2][(k >> 2) & 1] for k in range(8)]


def mean_straus(n=20000, seed=1):
    rng = random.Random(seed)
    s = m = 0
    for _ in range(n):
        a, b = straus(corner_weights([rng.randrange(1 << Q) for _ in range(3)]))
        s += a
        m += b
    return s / n, m / n


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mul", type=float, required=True)
    ap.add_argument("--sqr", type=float, required=True)
    ap.add_argument("--mul-p", type=float, required=True)
    ap.add_argument("--sqr-p", type=float, required=True)
    ap.add_argument("--bench", nargs="*", default=[])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--mult-ns", type=float,
                    help="one 64×64→128-bit multiplication, ns (`cargo run --release -p "
                    "crypt3d-core --example mulfloor`): adds the multiplier's floor, "
                    "2·L² multiplications a product and 1.5·L² a squaring of L limbs")
    a = ap.parse_args()

    ss, sm = mean_straus()
    user = fixed_window_power(USER_SHARE, openssl_window(USER_SHARE))
    server = fixed_window_power(SERVER_SHARE, openssl_window(SERVER_SHARE))
    # The trapdoor's power: OpenSSL's windows (the `openssl` feature, the
    # 3dcrypt binary's default), as every power above.
    trap = fixed_window_power(P_BITS, openssl_window(P_BITS))
    # Compositing: two products per ray (e1, e2) of 17-bit weights, about 7
    # products a base (multiexp.rs) and one conversion; re-randomisation:
    # two fixed-base powers by r (4-bit rows) per pixel.
    composite = 2 * (7 + 1)
    rerand = 2 * -(-R_BITS // 4) / SAMPLES_PER_PIXEL
    steps = [
        ("encrypt, per voxel", "encrypt_us_per_voxel",
         "2 ciphertexts × (g^r, h^r) by 4-bit fixed-base rows",
         0, 4 * -(-R_BITS // 4), 0, 0),
        ("validate (direct ingest), per voxel", "ingest_us_per_voxel",
         "4 elements × (a reduction and a product modulo n)",
         0, 0, 0, 8),
        ("public, per sample", "public_us_per_sample",
         f"4 prepared Straus products of 8 corners ({ss:.1f} S + {sm:.1f} M each)",
         4 * ss, 4 * sm, 0, 0),
        ("public pre-decryption, per pixel", "public_predecrypt_us_per_pixel",
         f"a power by the {SERVER_SHARE}-bit server share",
         server[0], server[1], 0, 0),
        ("private, per sample", "private_us_per_sample",
         f"a power by p − 1 modulo p²; compositing; re-randomisation ÷ {SAMPLES_PER_PIXEL}",
         0, composite + rerand, trap[0], trap[1]),
        ("user, per pixel", "user_us_per_pixel",
         f"a power by the {USER_SHARE}-bit user share",
         user[0], user[1], 0, 0),
    ]
    today = {}
    if a.bench:
        rows = []
        for f in a.bench:
            with open(f) as fh:
                lines = [l for l in fh.read().splitlines() if l.startswith("{")]
            rows.append(json.loads(lines[-1]))
        for _, key, *_ in steps:
            vals = [r[key] for r in rows if r.get(key) is not None]
            if vals:
                today[key] = statistics.median(vals) * a.threads
    hw = ""
    if a.mult_ns:
        hw = " multiplier floor core-µs |"
    print(f"| step | work | S + M at 4096 bits (n²) | S + M at 2048 bits (p², n) | floor core-µs |{hw} today core-µs | today ÷ floor |")
    print("|---|---|---|---|---|" + ("---|" if hw else "") + "---|---|")
    for name, key, work, s, m, sp, mp in steps:
        floor = s * a.sqr + m * a.mul + sp * a.sqr_p + mp * a.mul_p
        t = today.get(key)
        tt = f"{t:,.0f}" if t is not None else "–"
        ratio = f"{t / floor:.2f}" if t is not None and floor else "–"
        hwc = ""
        if a.mult_ns:
            l, lp = 64, 32
            f = a.mult_ns / 1000 * (s * 1.5 * l * l + m * 2 * l * l + sp * 1.5 * lp * lp + mp * 2 * lp * lp)
            hwc = f" {f:,.0f} |"
        print(f"| {name} | {work} | {s:,.0f} + {m:,.0f} | {sp:,.0f} + {mp:,.0f} | {floor:,.0f} |{hwc} {tt} | {ratio} |")


if __name__ == "__main__":
    main()
