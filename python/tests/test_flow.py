"""The file flow from Python: a nibabel image packed, stored, rendered,
composited and decrypted to a numpy array, bit-exact against the CLI run
on the NIfTI file the image was saved to."""

import pathlib

import nibabel as nib
import numpy as np
import pytest
from PIL import Image

import crypt3d


def phantom(side: int = 10) -> np.ndarray:
    """An int16 ball with a brighter off-centre core, indexed [x, y, z]."""
    x, y, z = np.meshgrid(*[np.linspace(-1, 1, side)] * 3, indexing="ij")
    ball = (x**2 + y**2 + z**2 < 0.8).astype(np.int16) * 300
    core = ((x - 0.3) ** 2 + y**2 + (z + 0.2) ** 2 < 0.1).astype(np.int16) * 600
    return ball + core


# Voxel to RAS: x mirrored (stored right to left), anisotropic spacing.
AFFINE = np.array(
    [[-1.5, 0.0, 0.0, 10.0], [0.0, 1.0, 0.0, -7.0], [0.0, 0.0, 2.0, 3.5], [0.0, 0.0, 0.0, 1.0]]
)


def render_py(parties, name: str, volume_file: pathlib.Path, out: pathlib.Path, **view):
    """bob's request of `name` framed on `volume_file`, through both
    clouds, decrypted from Python."""
    bob = crypt3d.User(parties.user_dir("bob"), "bob")
    request, pending = bob.request(volume=volume_file, width=12, height=10, **view)
    crypt3d.PublicCloud(parties.public).render(name, request, out / f"{name}.partial")
    crypt3d.PrivateCloud(parties.private).finish(out / f"{name}.partial", out / f"{name}.image")
    return bob.decrypt(pending, out / f"{name}.image")


def render_cli(cli, parties, name: str, volume_file: pathlib.Path, out: pathlib.Path, *view):
    """The same request made and decrypted by the CLI: the PNG's pixels."""
    keys = parties.user_dir("bob")
    req, pending = out / f"{name}.cli.req", out / f"{name}.cli.pending"
    cli("request", "--keys", keys, "--user", "bob", "--width", 12, "--height", 10,
        "--volume", volume_file, "--out", req, "--pending", pending, *view)
    cli("render", "--public", parties.public, "--volume", name, "--request", req,
        "--out", out / f"{name}.cli.partial")
    cli("finish", "--private", parties.private, "--in", out / f"{name}.cli.partial",
        "--out", out / f"{name}.cli.image")
    png = out / f"{name}.cli.png"
    cli("decrypt", "--keys", keys, "--pending", pending, "--in", out / f"{name}.cli.image",
        "--out", png)
    return np.asarray(Image.open(png))


def test_nibabel_image_round_trip_is_bit_exact_against_the_cli(parties, cli, tmp_path):
    img = nib.Nifti1Image(phantom(), AFFINE)
    nii = tmp_path / "ball.nii.gz"
    nib.save(img, nii)
    alice = parties.user_dir("alice")

    # The same volume three ways: the nibabel image, the array with its
    # affine, and the file through the CLI.
    assert crypt3d.pack(img, keys=alice, user="alice", out=tmp_path / "img.3dv") == []
    # Without an affine the orientation is assumed, and said so.
    (note,) = crypt3d.pack(phantom(4), keys=alice, user="alice", out=tmp_path / "plain.3dv")
    assert "no patient orientation" in note
    crypt3d.pack(phantom(), affine=AFFINE, keys=alice, user="alice", out=tmp_path / "arr.3dv")
    cli("pack", "--input", nii, "--keys", alice, "--user", "alice", "--out", tmp_path / "cli.3dv")
    public = crypt3d.PublicCloud(parties.public)
    assert public.store("img", tmp_path / "img.3dv", ["bob"]) == ["alice", "bob"]
    assert public.store("arr", tmp_path / "arr.3dv", ["bob"]) == ["alice", "bob"]
    cli("store", "--public", parties.public, "--volume", "cli", "--allow", "bob", tmp_path / "cli.3dv")

    view = {"view": "left", "azimuth": 20.0}
    cli_args = ("--view", "left", "--azimuth", "20")
    from_img = render_py(parties, "img", tmp_path / "img.3dv", tmp_path, **view)
    from_arr = render_py(parties, "arr", tmp_path / "arr.3dv", tmp_path, **view)
    from_cli = render_cli(cli, parties, "cli", tmp_path / "cli.3dv", tmp_path, *cli_args)
    # Python's own decryption of the CLI's stored volume, too.
    from_cli_py = render_py(parties, "cli", tmp_path / "cli.3dv", tmp_path, **view)

    assert from_img.dtype == np.uint8 and from_img.shape == (10, 12, 3)
    assert from_img.any(), "the view shows nothing: the test would prove little"
    np.testing.assert_array_equal(from_img, from_cli)
    np.testing.assert_array_equal(from_arr, from_cli)
    np.testing.assert_array_equal(from_cli_py, from_cli)


def test_the_orientation_of_the_affine_is_honoured(parties, tmp_path):
    """The same voxels stored mirrored along x (and said so by the affine)
    give the same picture; without the affine they give its mirror."""
    alice = parties.user_dir("alice")
    vol = phantom(8)
    ras = np.diag([1.0, 1.0, 1.0, 1.0])
    mirrored = ras.copy()
    mirrored[0, 0] = -1.0
    # The shared layout: the orientation is the header's, whatever the
    # layout, and this one is quicker to make.
    for name, values, affine in (("a", vol, ras), ("b", vol[::-1], mirrored), ("c", vol[::-1], ras)):
        with pytest.warns(UserWarning, match="shared-e1 layout lets anyone"):
            crypt3d.pack(values, affine=affine, layout="shared", keys=alice, user="alice",
                         out=tmp_path / f"{name}.3dv")
    public = crypt3d.PublicCloud(parties.public)
    for name in "abc":
        public.store(f"o{name}", tmp_path / f"{name}.3dv", ["bob"])
    a, b, c = (render_py(parties, f"o{n}", tmp_path / f"{n}.3dv", tmp_path) for n in "abc")
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_backgrounds_and_a_per_pixel_render(parties, tmp_path):
    alice = parties.user_dir("alice")
    crypt3d.pack(phantom(10), keys=alice, user="alice", out=tmp_path / "p.3dv")
    crypt3d.PublicCloud(parties.public).store("pp", tmp_path / "p.3dv", ["bob"])
    bob = crypt3d.User(parties.user_dir("bob"), "bob")
    request, pending = bob.request(volume=tmp_path / "p.3dv", width=6, height=6,
                                   colour_predecryption="per-pixel")
    assert "redacted" in repr(pending) and pending.user == "bob" and pending.size == (6, 6)
    public = crypt3d.PublicCloud(parties.public)
    public.render("pp", request, tmp_path / "pp.partial")
    crypt3d.PrivateCloud(parties.private).finish(
        tmp_path / "pp.partial", tmp_path / "pp.image", tmp_path / "pp.pixels")
    public.predecrypt(tmp_path / "pp.pixels", tmp_path / "pp.pre")
    with pytest.raises(crypt3d.Error, match="pre-decrypted pixels|pixels"):
        bob.decrypt(pending, tmp_path / "pp.image")
    black = bob.decrypt(pending, tmp_path / "pp.image", tmp_path / "pp.pre")
    white = bob.decrypt(pending, tmp_path / "pp.image", tmp_path / "pp.pre", background="white")
    rgba = bob.decrypt(pending, tmp_path / "pp.image", tmp_path / "pp.pre", background="none")
    assert black.shape == (6, 6, 3) and rgba.shape == (6, 6, 4)
    # Where nothing was hit, the background shows; where the ball is, the
    # same colour over either.
    empty = rgba[..., 3] == 0
    assert empty.any() and (~empty).any()
    assert (black[empty] == 0).all() and (white[empty] == 255).all()
    # A pending state survives a file, as the CLI keeps it.
    pending.save(tmp_path / "pending.3dk")
    again = crypt3d.Pending.load(tmp_path / "pending.3dk", parties.user_dir("bob"))
    np.testing.assert_array_equal(
        bob.decrypt(again, (tmp_path / "pp.image").read_bytes(), (tmp_path / "pp.pre").read_bytes()),
        black)


def test_progress_is_reported_and_its_exception_stops_the_call(parties, tmp_path):
    alice = parties.user_dir("alice")
    seen = []
    crypt3d.pack(phantom(8), keys=alice, user="alice", out=tmp_path / "g.3dv",
                 progress=lambda d, t: seen.append((d, t)))
    assert seen and seen[-1][0] == seen[-1][1] == 8**3

    def stop(done, total):
        raise KeyboardInterrupt("enough")

    with pytest.raises(KeyboardInterrupt, match="enough"):
        crypt3d.PublicCloud(parties.public).store("g", tmp_path / "g.3dv", ["bob"], progress=stop)
