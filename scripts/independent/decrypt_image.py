#!/usr/bin/env python3
"""An independent reader of 3dcrypt key files and messages, written from
protocol/KEYS.md and render-core/MESSAGES.md alone (no Rust source).

Given an image user's directory, its pending request, the request it sent
and the encrypted image it got back, it:

  1. reads params.3dk and keys.3dk (3DCKEY containers), recomputes the
     params fingerprints and checks that every key names them, and checks
     that each encryption key h = g^x1 mod n^2 where it can (the colour one);
  2. reads pending.3dk, the request and the image (magic, version, postcard
     body, no trailing bytes) and checks the image's request digest against
     SHA-256("3dcrypt-render-request-v1\\0" || request);
  3. decrypts every pixel with the colour share (UserDec), unpacks the three
     slots of the image's slot width, scales and composites over black
     (MESSAGES.md section 7), undoes the ChaCha20 Fisher-Yates permutation,
  4. compares the result with the PNG the CLI wrote (by default RGB, the
     image over opaque black), pixel for pixel, and
  5. given the partial render the image was made from and the private
     cloud's directory (--partial, --private-dir), does the private cloud's
     work again (MESSAGES.md section 5.1: opacity decryption with the
     opacity keys of opacity-keys.3dk, front-to-back weights, the weighted
     products) and compares the encrypted image it gets with the one the
     private cloud wrote, byte for byte;
  6. for a per-pixel image, decrypts the pre-decrypted pixels the public
     cloud sent (--pixels, 3DPX) instead; given the pixels the private
     cloud sent for pre-decryption and the public cloud's directory
     (--pixel-request, --public-dir), does the public cloud's
     pre-decryption again with the user's server share from keystore.3dk
     (MESSAGES.md section 6) and compares it byte for byte; and with
     --partial too, checks that each recomputed product encrypts the pixel
     the user decrypted (the private cloud re-randomises it, so its bytes
     cannot be recomputed, only its plaintext).

Exit 0 and one line "ok: ..." when everything matches; 1 with the reason
otherwise. Standard library only.
"""
import argparse
import hashlib
import struct
import sys
import zlib


class Reader:
    """postcard: unsigned varints (LEB128) for integers and lengths, raw
    bytes for u8 and fixed arrays, IEEE-754 little-endian for f64."""

    def __init__(self, data, what):
        self.d, self.i, self.what = data, 0, what

    def fail(self, why):
        raise SystemExit(f"{self.what}: {why} at byte {self.i}")

    def raw(self, n):
        if self.i + n > len(self.d):
            self.fail(f"truncated (wanted {n} bytes)")
        b = self.d[self.i:self.i + n]
        self.i += n
        return b

    def u8(self):
        return self.raw(1)[0]

    def varint(self, max_bits=64):
        """KEYS.md section 2: at most ceil(max_bits / 7) bytes, the value
        within the type; a non-minimal encoding within that is accepted."""
        v, count = 0, 0
        while True:
            b = self.u8()
            v |= (b & 0x7F) << (7 * count)
            count += 1
            if not b & 0x80:
                break
            if count >= -(-max_bits // 7):
                self.fail("overlong varint")
        if v >> max_bits:
            self.fail("varint out of range")
        return v

    def u32(self):
        return self.varint(32)

    def u64(self):
        return self.varint(64)

    def bool(self):
        b = self.u8()
        if b > 1:
            self.fail("bad bool")
        return b == 1

    def f64(self):
        return struct.unpack("<d", self.raw(8))[0]

    def bytes(self):
        return self.raw(self.varint())

    def string(self):
        return self.bytes().decode("utf-8")

    def uint(self, width):
        b = self.bytes()
        if len(b) != width:
            self.fail(f"integer of {len(b)} bytes, {width} expected")
        return int.from_bytes(b, "little")

    def end(self):
        if self.i != len(self.d):
            self.fail(f"{len(self.d) - self.i} trailing bytes")


KINDS = {"params": 1, "master": 2, "user keys": 3, "key store": 4,
         "opacity keys": 5, "policy": 6, "pending": 7, "colour public": 8,
         "render record": 9}


def container(path, kind):
    data = open(path, "rb").read()
    if len(data) < 11 or data[:6] != b"3DCKEY":
        raise SystemExit(f"{path}: not a 3DCKEY container")
    if len(data) < 43 or hashlib.sha256(data[:-32]).digest() != data[-32:]:
        raise SystemExit(f"{path}: checksum mismatch (corrupted)")
    data = data[:-32]
    version, code, bits = struct.unpack("<HBH", data[6:11])
    if code != KINDS[kind]:
        raise SystemExit(f"{path}: kind {code}, {KINDS[kind]} ({kind}) expected")
    want = 4 if kind == "user keys" else 3
    if version != want:
        raise SystemExit(f"{path}: container version {version}, {want} expected")
    return bits, Reader(data[11:], str(path))


def sizes(bits):
    h = bits // 8          # bytes of n
    l = 2 * h              # bytes of n^2
    w = l + 16             # bytes of a user share (two limbs more)
    return h, l, w


def fingerprint(bits, n, g):
    h, l, _ = sizes(bits)
    m = hashlib.sha256()
    m.update(b"3dcrypt-params-v1\0")
    m.update(struct.pack("<I", bits))
    m.update(n.to_bytes(h, "little"))
    m.update(g.to_bytes(l, "little"))
    return m.digest()


def read_params(r, bits):
    h, l, _ = sizes(bits)
    out = []
    for _ in range(2):  # colour, opacity
        n, g = r.uint(h), r.uint(l)
        if n % 2 == 0 or n.bit_length() != bits or not 1 < g < n * n:
            r.fail("invalid params")
        out.append((n, g, fingerprint(bits, n, g)))
    return out


# KEYS.md section 2: the exponent bounds of each profile (0 full, 1 half,
# 2 short): the bits of the master secret; shares have 128 more.
def secret_bits(profile, bits):
    kappa = 80 if bits < 2048 else (112 if bits < 3072 else 128)
    return {0: bits, 1: bits // 2, 2: 2 * kappa}[profile]


def read_profile(r):
    profile = r.varint()
    if profile > 2:
        r.fail("unknown profile")
    return profile


def read_share(r, width, bits):
    fp = r.raw(32)
    profile = read_profile(r)
    value = r.uint(width)
    negative = r.bool()
    if value >= 1 << (secret_bits(profile, bits) + 128):
        r.fail("share above its profile's bound")
    return fp, value, negative


def read_public(r, bits):
    _, l, _ = sizes(bits)
    fp = r.raw(32)
    read_profile(r)
    return fp, r.uint(l)


def read_view(r):
    eye = [r.f64() for _ in range(3)]
    target = [r.f64() for _ in range(3)]
    up = [r.f64() for _ in range(3)]
    proj = r.u32()
    if proj > 1:
        r.fail("bad projection")
    proj_value = r.f64()
    width, height, step = r.u32(), r.u32(), r.f64()
    return dict(eye=eye, target=target, up=up, projection=(proj, proj_value),
                width=width, height=height, step=step)


def message(path, magic):
    data = open(path, "rb").read()
    if data[:4] != magic:
        raise SystemExit(f"{path}: magic {data[:4]!r}, {magic!r} expected")
    (version,) = struct.unpack("<H", data[4:6])
    if version != 7:
        raise SystemExit(f"{path}: message version {version}, 7 expected")
    return data, Reader(data[6:], str(path))


def read_fixed(r):
    return dict(q=r.u32(), f=r.u32(), max_samples=r.u32())


def read_header(r):
    """The header every answer starts with (MESSAGES.md section 1.1)."""
    hd = dict(user=r.string(), request_id=r.raw(16), digest=r.raw(32),
              bits=r.u32(), layout=r.u32(), mode=r.u32(), fixed=read_fixed(r),
              slot=r.u32(), width=r.u32(), height=r.u32())
    if hd["layout"] > 1 or hd["mode"] > 1:
        r.fail("unknown layout or mode")
    if not 8 <= hd["slot"] <= 64:
        r.fail("slot_bits out of range")
    return hd


def read_opacity_keys(path, bits):
    """opacity-keys.3dk (KEYS.md kind 5): the users served, then one
    opacity decryption key per opacity instance (fingerprint -> x^A)."""
    kbits, r = container(path, "opacity keys")
    if kbits != bits:
        raise SystemExit(f"{path}: keys of {kbits} bits, {bits} expected")
    _, _, width_w = sizes(bits)
    users = [r.string() for _ in range(r.varint())]
    keys = {}
    for _ in range(r.varint()):
        fp, x, negative = read_share(r, width_w, bits)
        if negative:
            r.fail("a negative opacity key")
        keys[fp] = x
    r.end()
    return users, keys


def read_server_share(public_dir, user, bits, fpc, nc):
    """The user's colour server share x2 from the public cloud's
    keystore.3dk (KEYS.md kind 4), signed; it MUST be a non-zero multiple
    of 2n (an annihilating share)."""
    kbits, r = container(f"{public_dir}/keystore.3dk", "key store")
    if kbits != bits:
        raise SystemExit(f"keystore.3dk: keys of {kbits} bits, {bits} expected")
    _, _, width_w = sizes(bits)
    found = None
    for _ in range(r.varint()):
        name = r.string()
        shares = []
        for _ in range(2):  # colour, then opacity
            fp, _profile, value = r.raw(32), read_profile(r), r.uint(width_w)
            negative = r.bool()
            if value >= 1 << (2 * bits):
                r.fail("a server share above 2^(2k)")
            shares.append((fp, value, negative))
        if name == user:
            found = shares
    for _ in range(r.varint()):
        r.string()
    r.end()
    if found is None:
        raise SystemExit(f"the public cloud holds no server share of {user}")
    # The enrolment id (KEYS.md kind 3) is derived from these shares.
    h = hashlib.sha256(b"3dcrypt-enrolment-v1\0")
    h.update(struct.pack("<Q", len(user.encode())) + user.encode())
    for fp, value, negative in found:
        h.update(fp + value.to_bytes(width_w, "little") + bytes([negative]))
    enrolment = h.digest()[:16]
    fp, value, negative = found[0]
    x2 = -value if negative else value
    if fp != fpc:
        raise SystemExit("the server share names other params")
    if x2 == 0 or x2 % (2 * nc):
        raise SystemExit("the server share is not a non-zero multiple of 2n")
    return x2, enrolment


def predecrypt_again(pixel_request, hd, nc, x2):
    """The public cloud's pre-decryption (MESSAGES.md section 6): each
    pixel (e1, e2) of the 3DPP message -> (e1, e2 * e1^(-x2)) mod n^2."""
    _, r = message(pixel_request, b"3DPP")
    if read_header(r) != hd:
        raise SystemExit("the pixel request's header is not the image's")
    hb, lb, _ = sizes(hd["bits"])
    cparams = r.bytes()
    pixels = r.bytes()
    r.end()
    if int.from_bytes(cparams[:hb], "little") != nc:
        raise SystemExit("the pixel request is for other params")
    if len(pixels) != hd["width"] * hd["height"] * 2 * lb:
        raise SystemExit("the pixel request has the wrong length")
    n2, out = nc * nc, bytearray()
    for j in range(hd["width"] * hd["height"]):
        e1 = int.from_bytes(pixels[2 * j * lb:(2 * j + 1) * lb], "little")
        e2 = int.from_bytes(pixels[(2 * j + 1) * lb:(2 * j + 2) * lb], "little")
        out += e1.to_bytes(lb, "little")
        out += (e2 * pow(e1, -x2, n2) % n2).to_bytes(lb, "little")
    return bytes(out)


def finish_again(partial_path, opacity_keys):
    """The private cloud's Rendering Finisher (MESSAGES.md section 5.1):
    the partial render -> the encrypted image's body fields (pixels,
    weight sums, transmittances), computed here. In per-pixel mode the
    pixels are the products before the private cloud re-randomises them."""
    _, r = message(partial_path, b"3DPR")
    hd = read_header(r)
    bits = hd["bits"]
    hb, lb, _ = sizes(bits)
    params = []
    for _ in range(2):
        p = r.bytes()
        if len(p) != hb + lb:
            r.fail("params of the wrong width")
        n, g = int.from_bytes(p[:hb], "little"), int.from_bytes(p[hb:], "little")
        params.append((n, g, fingerprint(bits, n, g)))
    sample_e1 = [r.bytes() for _ in range(2)]
    lengths = [r.u32() for _ in range(r.varint())]
    samples = r.bytes()
    r.end()
    (nc, _, _), (no, _, fpo) = params
    n2c, n2o = nc * nc, no * no
    if fpo not in opacity_keys:
        raise SystemExit("the private cloud holds no key of the partial render's opacity params")
    xa = opacity_keys[fpo]
    w, h = hd["width"], hd["height"]
    shared = hd["layout"] == 0
    per = (2 if shared else 4) * lb
    if len(lengths) != w * h or len(samples) != sum(lengths) * per:
        raise SystemExit("the partial render's lengths disagree with its size")
    q, f = hd["fixed"]["q"], hd["fixed"]["f"]
    big_m = 255 << (3 * q)
    el = lambda b: int.from_bytes(b, "little")
    if shared:
        e1_inv_a = pow(el(sample_e1[1]), -xa, n2o)
    pixels, sums, trans, at = bytearray(), [], [], 0
    for length in lengths:
        t, k, p1, p2 = 1 << f, 0, 1, 1
        for _ in range(length):
            s = samples[at:at + per]
            at += per
            if t == 0:
                continue  # nothing behind an opaque sample contributes
            if shared:
                c2, a2 = el(s[:lb]), el(s[lb:])
                u = a2 * e1_inv_a % n2o
            else:
                c1, c2 = el(s[:lb]), el(s[lb:2 * lb])
                a1, a2 = el(s[2 * lb:3 * lb]), el(s[3 * lb:])
                u = a2 * pow(a1, -xa, n2o) % n2o
            if (u - 1) % no:
                raise SystemExit("an opacity sample does not decrypt")
            a = (u - 1) // no
            if a > big_m:
                raise SystemExit("an opacity sample above M")
            weight = t
            t -= t * a // big_m
            if weight:
                p2 = p2 * pow(c2, weight, n2c) % n2c
                if not shared:
                    p1 = p1 * pow(c1, weight, n2c) % n2c
                k += weight
        if not shared:
            pixels += p1.to_bytes(lb, "little")
        pixels += p2.to_bytes(lb, "little")
        if shared:
            sums.append(k)
        trans.append(t)
    return hd, bytes(pixels), sums, trans


# ChaCha20 (RFC 7539 block function, 64-bit counter, 64-bit stream id 0),
# as the permutation's generator.
def chacha20_blocks(key):
    k = struct.unpack("<8I", key)
    counter = 0
    while True:
        s = [0x61707865, 0x3320646E, 0x79622D32, 0x6B206574, *k,
             counter & 0xFFFFFFFF, counter >> 32, 0, 0]
        x = s[:]

        def qr(a, b, c, d):
            x[a] = (x[a] + x[b]) & 0xFFFFFFFF; x[d] ^= x[a]; x[d] = ((x[d] << 16) | (x[d] >> 16)) & 0xFFFFFFFF
            x[c] = (x[c] + x[d]) & 0xFFFFFFFF; x[b] ^= x[c]; x[b] = ((x[b] << 12) | (x[b] >> 20)) & 0xFFFFFFFF
            x[a] = (x[a] + x[b]) & 0xFFFFFFFF; x[d] ^= x[a]; x[d] = ((x[d] << 8) | (x[d] >> 24)) & 0xFFFFFFFF
            x[c] = (x[c] + x[d]) & 0xFFFFFFFF; x[b] ^= x[c]; x[b] = ((x[b] << 7) | (x[b] >> 25)) & 0xFFFFFFFF

        for _ in range(10):
            qr(0, 4, 8, 12); qr(1, 5, 9, 13); qr(2, 6, 10, 14); qr(3, 7, 11, 15)
            qr(0, 5, 10, 15); qr(1, 6, 11, 12); qr(2, 7, 8, 13); qr(3, 4, 9, 14)
        for i in range(16):
            yield (x[i] + s[i]) & 0xFFFFFFFF
        counter += 1


def permutation(n, seed):
    words = chacha20_blocks(seed)

    def next_u64():
        lo = next(words)
        return lo | (next(words) << 32)

    perm = list(range(n))
    top = (1 << 64) - 1
    for i in range(n - 1, 0, -1):
        m = i + 1
        zone = top - (top % m)
        while True:
            v = next_u64()
            if v < zone:
                break
        j = v % m
        perm[i], perm[j] = perm[j], perm[i]
    return perm


def read_png(path):
    """(width, height, pixels): 8-bit RGB (3-tuples) or RGBA (4-tuples)."""
    data = open(path, "rb").read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise SystemExit(f"{path}: not a PNG")
    i, idat, w = 8, b"", None
    while i < len(data):
        (ln,) = struct.unpack(">I", data[i:i + 4])
        kind, body = data[i + 4:i + 8], data[i + 8:i + 8 + ln]
        if kind == b"IHDR":
            w, h, depth, colour = struct.unpack(">IIBB", body[:10])
            if depth != 8 or colour not in (2, 6):
                raise SystemExit(f"{path}: not 8-bit RGB or RGBA")
            bpp = 3 if colour == 2 else 4
        elif kind == b"IDAT":
            idat += body
        i += 12 + ln
    raw, stride, rows, prev = zlib.decompress(idat), bpp * w, [], bytearray(bpp * w)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for x in range(stride):
            a = line[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if f == 1:
                line[x] = (line[x] + a) & 255
            elif f == 2:
                line[x] = (line[x] + b) & 255
            elif f == 3:
                line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[x] = (line[x] + pred) & 255
        rows.append(bytes(line))
        prev = line
    px = b"".join(rows)
    return w, h, [tuple(px[k:k + bpp]) for k in range(0, len(px), bpp)]


def attach_pixels(a, hd, own, lb):
    """A per-pixel image's pixels: the 3DPX message the public cloud sent
    (MESSAGES.md section 6), whose header MUST equal the image's."""
    if not a.pixels:
        raise SystemExit("a per-pixel image needs its pre-decrypted pixels (--pixels)")
    if own:
        raise SystemExit("a per-pixel image carries pixels of its own")
    _, r = message(a.pixels, b"3DPX")
    if read_header(r) != hd:
        raise SystemExit("the pre-decrypted pixels' header is not the image's")
    pixels = r.bytes()
    r.end()
    if len(pixels) != hd["width"] * hd["height"] * 2 * lb:
        raise SystemExit("the pre-decrypted pixels have the wrong length")
    return pixels


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--user-dir", required=True)
    ap.add_argument("--pending", required=True)
    ap.add_argument("--request", required=True)
    ap.add_argument("--image", required=True)
    ap.add_argument("--png", required=True)
    ap.add_argument("--partial", help="the partial render the image was finished from")
    ap.add_argument("--private-dir", help="the private cloud's directory (its opacity keys)")
    ap.add_argument("--pixels", help="a per-pixel image's pre-decrypted pixels (3DPX)")
    ap.add_argument("--pixel-request", help="the pixels sent for pre-decryption (3DPP)")
    ap.add_argument("--public-dir", help="the public cloud's directory (its key store)")
    a = ap.parse_args()
    if (a.partial is None) != (a.private_dir is None):
        raise SystemExit("--partial and --private-dir go together")
    if (a.pixel_request is None) != (a.public_dir is None):
        raise SystemExit("--pixel-request and --public-dir go together")

    bits, r = container(f"{a.user_dir}/params.3dk", "params")
    (nc, gc, fpc), (_, _, fpo) = read_params(r, bits)
    r.end()
    kbits, r = container(f"{a.user_dir}/keys.3dk", "user keys")
    if kbits != bits:
        raise SystemExit("keys and params of different sizes")
    _, _, width_w = sizes(bits)
    user = r.string()
    fp, x1, negative = read_share(r, width_w, bits)
    if fp != fpc or negative or x1 == 0:
        raise SystemExit("the colour share does not name the colour params")
    ek = [read_public(r, bits) for _ in range(2)]
    enrolment = r.raw(16)
    r.end()
    n2 = nc * nc
    if ek[0][0] != fpc or ek[1][0] != fpo:
        raise SystemExit("an encryption key names other params")
    if ek[0][1] != pow(gc, x1, n2):
        raise SystemExit("the colour encryption key is not g^x1")

    _, r = container(a.pending, "pending")
    p_user, p_id, seed = r.string(), r.raw(16), r.raw(32)
    view = read_view(r)
    p_digest = r.raw(32)
    r.end()
    if p_user != user:
        raise SystemExit("the pending request is another user's")

    req_bytes, r = message(a.request, b"3DRQ")
    r_user, r_id = r.string(), r.raw(16)
    read_view(r)
    # The seed travels sealed to the public cloud (HPKE, 80 bytes): the
    # user takes its own copy from the pending state, and checks that the
    # request does not carry it in the clear.
    sealed_len = r.varint(32)
    if sealed_len != 80:
        raise SystemExit(f"the sealed seed has {sealed_len} bytes, 80 expected")
    r.raw(sealed_len)
    fps, r_enrolment, mode = r.raw(64), r.raw(16), r.u32()
    r.end()
    if r_enrolment != enrolment:
        raise SystemExit("the request names another enrolment than the user's keys")
    if seed in req_bytes:
        raise SystemExit("the request carries the permutation seed in the clear")
    digest = hashlib.sha256(b"3dcrypt-render-request-v1\0" + req_bytes).digest()
    if (r_user, r_id) != (user, p_id) or fps != fpc + fpo or digest != p_digest:
        raise SystemExit("the request and the pending state disagree")

    _, r = message(a.image, b"3DEI")
    hd = read_header(r)
    i_user, i_id, i_digest, mbits = hd["user"], hd["request_id"], hd["digest"], hd["bits"]
    layout, i_mode, fixed, slot = hd["layout"], hd["mode"], hd["fixed"], hd["slot"]
    w, h = hd["width"], hd["height"]
    cparams, sample_e1 = r.bytes(), r.bytes()
    pixels = r.bytes()
    k = [r.u64() for _ in range(r.varint())]
    t = [r.u64() for _ in range(r.varint())]
    r.end()
    hb, lb, _ = sizes(bits)
    if (i_user, i_id, mbits) != (user, p_id, bits) or i_digest != digest:
        raise SystemExit("the image answers another request")
    if int.from_bytes(cparams[:hb], "little") != nc or (w, h) != (view["width"], view["height"]):
        raise SystemExit("the image is for other params or another size")
    if len(t) != w * h:
        raise SystemExit("the image's transmittances do not cover its pixels")
    checks, x2 = [], None
    if i_mode == 1:
        pixels = attach_pixels(a, hd, pixels, lb)
        if a.pixel_request:
            x2, held = read_server_share(a.public_dir, user, bits, fpc, nc)
            if held != enrolment:
                raise SystemExit("the user's keys name another enrolment than the public cloud's shares")
            if predecrypt_again(a.pixel_request, hd, nc, x2) != pixels:
                raise SystemExit("the public cloud's pre-decryption differs from its recomputation")
            checks.append("the public cloud's pre-decryption recomputed, byte for byte")
    products = None
    if a.partial:
        _, opacity = read_opacity_keys(f"{a.private_dir}/opacity-keys.3dk", bits)
        p_hd, p_pixels, p_sums, p_trans = finish_again(a.partial, opacity)
        if p_hd != hd:
            raise SystemExit("the image's header is not the partial render's")
        if i_mode == 0:
            if (p_pixels, p_sums, p_trans) != (pixels, k, t):
                raise SystemExit("the private cloud's image differs from its recomputation")
            checks.append("the private cloud's compositing recomputed, byte for byte")
        else:
            if (p_sums, p_trans) != (k, t):
                raise SystemExit("the private cloud's image differs from its recomputation")
            if x2 is None:
                raise SystemExit("--partial of a per-pixel image needs --pixel-request and --public-dir")
            products = p_pixels
            checks.append("the private cloud's compositing recomputed (each product encrypts "
                          "the pixel decrypted; its bytes are re-randomised)")

    shift, f = 3 * fixed["q"] + fixed["f"], fixed["f"]
    rnd = lambda v, s: (v + ((1 << s) >> 1)) >> s
    out = [None] * (w * h)
    perm = permutation(w * h, seed)
    for j in range(w * h):
        if layout == 0:  # shared e1: e2 only, e1 = sample_e1^K
            e2 = int.from_bytes(pixels[j * lb:(j + 1) * lb], "little")
            e1 = pow(int.from_bytes(sample_e1, "little"), k[j], n2)
        else:
            e1 = int.from_bytes(pixels[2 * j * lb:(2 * j + 1) * lb], "little")
            e2 = int.from_bytes(pixels[(2 * j + 1) * lb:(2 * j + 2) * lb], "little")
        u = e2 * pow(e1, -x1, n2) % n2
        if (u - 1) % nc:
            raise SystemExit(f"pixel {j} does not decrypt")
        d = (u - 1) // nc
        if products is not None:
            p1 = int.from_bytes(products[2 * j * lb:(2 * j + 1) * lb], "little")
            p2 = int.from_bytes(products[(2 * j + 1) * lb:(2 * j + 2) * lb], "little")
            if p2 * pow(p1, -(x1 + x2), n2) % n2 != u:
                raise SystemExit(f"the private cloud's image differs from its recomputation "
                                 f"(pixel {j} is not the product of its samples)")
        slots = [(d >> (slot * c)) & ((1 << slot) - 1) for c in range(3)]
        if d >> (3 * slot):
            raise SystemExit(f"pixel {j} overflows its slots")
        rgb = [min(rnd(s, shift) + rnd(0 * t[j], f), 255) for s in slots]
        alpha = min(rnd(((1 << f) - t[j]) * 255, f), 255)
        out[perm[j]] = (*rgb, alpha)

    pw, ph, png = read_png(a.png)
    if (pw, ph) != (w, h):
        raise SystemExit("the PNG has another size")
    # The CLI's default PNG is RGB: the image over opaque black, whose
    # colours are the associated ones computed here.
    if png and len(png[0]) != 3:
        raise SystemExit("compare needs the PNG of decrypt's default background (RGB)")
    bad = sum(1 for x, y in zip(out, png) if tuple(x[:3]) != tuple(y))
    if bad:
        raise SystemExit(f"{bad} of {w * h} pixels differ from the CLI's decryption")
    mode = "per-pixel" if i_mode == 1 else "per-sample"
    print(f"ok: {user}'s {w}x{h} image decrypted independently, equal to the CLI's "
          f"({'shared' if layout == 0 else 'per-voxel'} layout, {mode}, {bits}-bit n)"
          + "".join(f"; {c}" for c in checks))


if __name__ == "__main__":
    main()
