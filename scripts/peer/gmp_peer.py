#!/usr/bin/env python3
"""A straightforward, single-threaded GMP implementation of the paper's
per-voxel pipeline: the peer `3dcrypt bench` is compared against.

It follows the 3DCrypt paper's scheme and pipeline in the per-voxel-randomness layout with the
exponent lengths the project used before its profiles (x uniform in
[1, n^2/2], user shares in [1, 2^127 n^2], r in [1, n/4]) and per-sample
colour and opacity pre-decryption, each step written the obvious way with
gmpy2's powmod and invert (no tables, no multi-exponentiation, no threads):

  encrypt + ingest (per voxel): for colour and opacity, e1 = g^r,
      e2 = e1^x1 (1 + D n); the public cloud's e2' = e1^x2 e2.
  public (per sample): the trilinear product of the 8 corner ciphertexts
      with 24-bit weights (e1 and e2 of both instances), then
      pre-decryption of both for the user, e2'' = e1^-x2' e2'.
  private (per sample): decrypt the opacity with the user's opacity share,
      composite front to back in integers, raise the colour e1, e2 to the
      sample's weight and multiply into the pixel.
  user (per pixel): decrypt the pixel's colour.

Every decrypted value is checked against the plaintext computation, so the
timings are of a pipeline that works. Prints one JSON object with the keys
of `3dcrypt bench --json` it measures (microseconds per item).

Usage: gmp_peer.py [--bits 1024] [--voxels 24] [--pixels 8] [--samples-per-pixel 3]
Needs gmpy2 (pip install gmpy2, or Debian's python3-gmpy2).
"""
import argparse
import json
import random
import time

import gmpy2
from gmpy2 import invert, mpz, powmod

Q, F = 8, 16  # weight bits, transmittance bits (FixedPoint::DEFAULT)


def keygen(bits, rng):
    while True:
        p = gmpy2.next_prime(mpz(rng.getrandbits(bits // 2)) | (mpz(3) << (bits // 2 - 2)))
        q = gmpy2.next_prime(mpz(rng.getrandbits(bits // 2)) | (mpz(3) << (bits // 2 - 2)))
        n = p * q
        if p != q and n.bit_length() == bits:
            break
    n2 = n * n
    a = mpz(rng.randrange(2, int(n2)))
    g = n2 - powmod(a, 2 * n, n2)
    x = mpz(rng.randrange(1, int(n2 // 2) + 1))
    return n, n2, g, x


def split(n2, x, rng):
    x1 = mpz(rng.randrange(1, int(n2 << 127) + 1))
    return x1, x - x1


def pow_signed(b, e, m):
    return powmod(b, e, m) if e >= 0 else powmod(invert(b, m), -e, m)


def L(u, n):
    assert (u - 1) % n == 0, "decryption failed"
    return (u - 1) // n


class Instance:
    def __init__(self, bits, rng):
        self.n, self.n2, self.g, self.x = keygen(bits, rng)
        self.owner = split(self.n2, self.x, rng)  # the outsourcer's shares
        self.user = split(self.n2, self.x, rng)   # the image user's shares

    def encrypt(self, d, rng):
        r = mpz(rng.randrange(1, int(self.n // 4) + 1))
        e1 = powmod(self.g, r, self.n2)
        return e1, powmod(e1, self.owner[0], self.n2) * (1 + d * self.n) % self.n2

    def ingest(self, c):
        e1, e2 = c
        return e1, pow_signed(e1, self.owner[1], self.n2) * e2 % self.n2

    def interpolate(self, corners, weights):
        e1 = e2 = mpz(1)
        for (c1, c2), w in zip(corners, weights):
            e1 = e1 * powmod(c1, w, self.n2) % self.n2
            e2 = e2 * powmod(c2, w, self.n2) % self.n2
        return e1, e2

    def predecrypt(self, c):
        e1, e2 = c
        return e1, pow_signed(e1, -self.user[1], self.n2) * e2 % self.n2

    def decrypt(self, c):
        e1, e2 = c
        return L(invert(powmod(e1, self.user[0], self.n2), self.n2) * e2 % self.n2, self.n)


def weights(rng):
    """Eight trilinear weights of q bits each axis, summing to 2^(3q)."""
    fx, fy, fz = (rng.randrange(1 << Q) for _ in range(3))
    ax = [(1 << Q) - fx, fx]
    ay = [(1 << Q) - fy, fy]
    az = [(1 << Q) - fz, fz]
    return [ax[i & 1] * ay[(i >> 1) & 1] * az[i >> 2] for i in range(8)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bits", type=int, default=1024)
    ap.add_argument("--voxels", type=int, default=24)
    ap.add_argument("--pixels", type=int, default=8)
    ap.add_argument("--samples-per-pixel", type=int, default=3)
    ap.add_argument("--seed", type=int, default=2026)
    a = ap.parse_args()
    rng = random.Random(a.seed)  # test randomness: not for real keys
    colour, opacity = Instance(a.bits, rng), Instance(a.bits, rng)
    slot = 64
    vox = [(rng.randrange(256), rng.randrange(256), rng.randrange(256), rng.randrange(1, 256))
           for _ in range(a.voxels)]
    pack = lambda r, g, b: r | g << slot | b << (2 * slot)

    t0 = time.perf_counter()
    stored = []
    for (r, g, b, al) in vox:
        cc, co = colour.encrypt(mpz(pack(r, g, b)), rng), opacity.encrypt(mpz(al), rng)
        stored.append((colour.ingest(cc), opacity.ingest(co)))
    t_store = time.perf_counter() - t0

    # The samples of each pixel: 8 random stored voxels and trilinear weights.
    pixels = [[(rng.sample(range(a.voxels), 8), weights(rng)) for _ in range(a.samples_per_pixel)]
              for _ in range(a.pixels)]
    samples = a.pixels * a.samples_per_pixel

    t0 = time.perf_counter()
    partial = []
    for px in pixels:
        ray = []
        for idx, w in px:
            c = colour.interpolate([stored[i][0] for i in idx], w)
            o = opacity.interpolate([stored[i][1] for i in idx], w)
            ray.append((colour.predecrypt(c), opacity.predecrypt(o)))
        partial.append(ray)
    t_public = time.perf_counter() - t0

    t0 = time.perf_counter()
    images = []
    full = 1 << F
    for ray in partial:
        t, e1, e2 = full, mpz(1), mpz(1)
        for c, o in ray:
            alpha = opacity.decrypt(o)  # in [0, 255 * 2^(3q)]
            assert alpha <= 255 << (3 * Q)
            # Integer compositing (the paper's front-to-back order): weight T_s, then T *= (1 - alpha).
            a16 = (alpha * full + (255 << (3 * Q)) // 2) // (255 << (3 * Q))
            w = (t * a16 + full // 2) >> F
            t = t - w
            if w:
                e1 = e1 * powmod(c[0], w, colour.n2) % colour.n2
                e2 = e2 * powmod(c[1], w, colour.n2) % colour.n2
        images.append((e1, e2))
    t_private = time.perf_counter() - t0

    t0 = time.perf_counter()
    out = [colour.decrypt(c) for c in images]
    t_user = time.perf_counter() - t0

    # The decrypted colours are the plaintext pipeline's.
    for px, ray, d in zip(pixels, partial, out):
        want, t = 0, full
        for (idx, w), (_, o) in zip(px, ray):
            alpha = sum(vox[i][3] * wi for i, wi in zip(idx, w))
            assert opacity.decrypt(o) == alpha
            a16 = (alpha * full + (255 << (3 * Q)) // 2) // (255 << (3 * Q))
            ws = (t * a16 + full // 2) >> F
            t -= ws
            want += ws * sum(pack(*vox[i][:3]) * wi for i, wi in zip(idx, w))
        assert d == want % colour.n, "the peer's pipeline decrypts wrong"

    us = 1e6
    print(json.dumps({
        "peer": "gmpy2 %s, %s, single thread" % (gmpy2.version(), gmpy2.mp_version()),
        "modulus_bits": a.bits,
        "layout": "per-voxel-e1",
        "colour_predecryption": "per-sample",
        "exponent_bits": {"x": 2 * a.bits - 1, "user_share": 2 * a.bits + 127,
                          "server_share": 2 * a.bits + 127, "r": a.bits - 2},
        "store_us_per_voxel": t_store * us / a.voxels,
        "public_us_per_sample": t_public * us / samples,
        "private_us_per_sample": t_private * us / samples,
        "user_us_per_pixel": t_user * us / a.pixels,
        "samples": samples,
    }))


if __name__ == "__main__":
    main()
