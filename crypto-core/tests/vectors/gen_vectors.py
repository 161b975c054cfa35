#!/usr/bin/env python3
"""Known-answer vectors for crypt3d-core, from an independent implementation.

Uses only the standard library (int arithmetic and the built-in three-argument
pow). Deterministic: `random.Random(seed)` is NOT a cryptographic generator,
which is fine for test vectors and nothing else.

Regenerate (from the repository root):

    python3 crypto-core/tests/vectors/gen_vectors.py crypto-core/tests/vectors

Each output file is a list of `[section]` headers followed by `key = value`
lines; integers are big-endian hex, zero-padded to the width of their Rust type
(n: 64H bits, elements of Z_{n^2}: 128H bits, key shares: 128H + 128 bits).

Exponent lengths follow the profiles of crypto-core/src/profile.rs: the
fixture's keys are of the default `full` profile (x uniform in [1, phi(n)/2],
shares below 2^(|n| + 128), r in [1, n/4]); one section per shorter profile
(`half`: x and r below 2^(|n|/2); `short`: below 2^(2 kappa), kappa = 80 at
1024 bits, 112 at 2048) checks a split, an encryption, its re-encryption and
both decryptions.
"""
import os
import random
import sys

SIZES = {1024: 0x3D1024, 2048: 0x3D2048}


def is_probable_prime(n, rng, rounds=40):
    if n < 2:
        return False
    for p in (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37):
        if n % p == 0:
            return n == p
    d, s = n - 1, 0
    while d % 2 == 0:
        d //= 2
        s += 1
    for _ in range(rounds):
        a = rng.randrange(2, n - 1)
        x = pow(a, d, n)
        if x in (1, n - 1):
            continue
        for _ in range(s - 1):
            x = x * x % n
            if x == n - 1:
                break
        else:
            return False
    return True


def random_prime(bits, rng):
    while True:
        c = rng.getrandbits(bits) | (1 << (bits - 1)) | (1 << (bits - 2)) | 1
        if is_probable_prime(c, rng):
            return c


def L(u, n):
    assert (u - 1) % n == 0
    return (u - 1) // n


def main(out_dir):
    for bits, seed in SIZES.items():
        rng = random.Random(seed)
        half = bits // 2
        while True:
            p = random_prime(half, rng)
            q = random_prime(half, rng)
            n = p * q
            if p != q and n.bit_length() == bits:
                break
        n2 = n * n
        while True:
            a = rng.randrange(2, n2)
            if a % p and a % q:
                break
        g = n2 - pow(a, 2 * n, n2)

        nw, ew, kw = bits // 4, bits // 2, bits // 2 + 32  # hex digits
        hx = lambda v, w: format(v, "0%dx" % w)
        lines = []
        sec = lambda name: lines.append("[%s]" % name)
        kv = lambda k, v, w: lines.append("%s = %s" % (k, hx(v, w)))

        phi_half = (p - 1) * (q - 1) // 2
        # g^phi_half = 1: phi(n)/2 is a multiple of the order of g.
        assert pow(g, phi_half, n2) == 1
        x = rng.randrange(1, phi_half + 1)
        users = {}
        sec("params")
        kv("n", n, nw)
        kv("g", g, ew)
        kv("x", x, ew)
        for name in ("a", "b"):
            x1 = rng.randrange(1, 1 << (bits + 128))
            x2 = x - x1
            users[name] = (x1, x2)
            kv("x1_" + name, x1, kw)
            kv("x2_" + name + "_mag", abs(x2), kw)
            lines.append("x2_%s_neg = %d" % (name, 1 if x2 < 0 else 0))
        # The factors (the trapdoor of CRT decryption), at n's width.
        kv("p", p, nw)
        kv("q", q, nw)
        x1a, x2a = users["a"]
        x1b, x2b = users["b"]

        # Fresh encryptions by user A, re-encrypted, pre-decrypted for B.
        for i in range(4):
            d = [0, 1, n - 1, rng.randrange(n)][i]
            r = rng.randrange(1, n // 4 + 1)
            e1 = pow(g, r, n2)
            e2 = pow(e1, x1a, n2) * (1 + d * n) % n2
            re2 = pow(e1, x2a, n2) * e2 % n2  # negative exponents: Python 3.8+ pow
            assert re2 == pow(g, r * x, n2) * (1 + d * n) % n2
            pe2 = pow(e1, -x2b, n2) * re2 % n2
            dd = L(pe2 * pow(e1, -x1b, n2) % n2, n)
            assert dd == d
            sec("encrypt")
            kv("d", d, nw)
            kv("r", r, nw)
            kv("e1", e1, ew)
            kv("e2", e2, ew)
            kv("reenc_e2", re2, ew)
            kv("predec_b_e2", pe2, ew)

        # Shared randomness: one r, several plaintexts (user A).
        r = rng.randrange(1, n // 4 + 1)
        e1 = pow(g, r, n2)
        mask = pow(e1, x1a, n2)
        sec("shared")
        kv("r", r, nw)
        kv("e1", e1, ew)
        for j in range(4):
            d = rng.randrange(1 << 200) if j else 0
            kv("d%d" % j, d, nw)
            kv("e2_%d" % j, mask * (1 + d * n) % n2, ew)

        # An 8-term product with 24-bit exponents of server-encrypted values.
        sec("product")
        acc1, acc2, total = 1, 1, 0
        for j in range(8):
            d = rng.randrange(256)
            r = rng.randrange(1, n // 4 + 1)
            c = rng.randrange(1 << 24)
            e1 = pow(g, r, n2)
            e2 = pow(g, r * x, n2) * (1 + d * n) % n2
            kv("e1_%d" % j, e1, ew)
            kv("e2_%d" % j, e2, ew)
            lines.append("c_%d = %d" % (j, c))
            acc1 = acc1 * pow(e1, c, n2) % n2
            acc2 = acc2 * pow(e2, c, n2) % n2
            total += c * d
        kv("prod_e1", acc1, ew)
        kv("prod_e2", acc2, ew)
        kv("sum", total % n, nw)

        # The shorter profiles: a split, an encryption, its re-encryption and
        # both decryptions, under their own master secret.
        kappa = 80 if bits < 2048 else (112 if bits < 3072 else 128)
        for name, sbits in (("half", bits // 2), ("short", 2 * kappa)):
            xs = rng.randrange(1, 1 << sbits)
            x1 = rng.randrange(1, 1 << (sbits + 128))
            x2 = xs - x1
            d = rng.randrange(n)
            r = rng.randrange(1, 1 << sbits)
            e1 = pow(g, r, n2)
            e2 = pow(e1, x1, n2) * (1 + d * n) % n2
            re2 = pow(e1, x2, n2) * e2 % n2
            assert re2 == pow(g, r * xs, n2) * (1 + d * n) % n2
            assert L(re2 * pow(e1, -xs, n2) % n2, n) == d
            sec(name)
            kv("x", xs, ew)
            kv("x1", x1, kw)
            kv("x2_mag", abs(x2), kw)
            lines.append("x2_neg = %d" % (1 if x2 < 0 else 0))
            kv("d", d, nw)
            kv("r", r, nw)
            kv("e1", e1, ew)
            kv("e2", e2, ew)
            kv("reenc_e2", re2, ew)

        path = os.path.join(out_dir, "n%d.txt" % bits)
        with open(path, "w") as f:
            f.write("# generated by gen_vectors.py; do not edit\n")
            f.write("\n".join(lines) + "\n")
        print("wrote", path)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__)))
