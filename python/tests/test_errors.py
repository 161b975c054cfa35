"""Bad input from Python: a typed exception with the library's one-line
message, never a crash."""

import numpy as np
import pytest

import crypt3d

from test_flow import phantom


def test_bad_volumes_are_refused_with_the_reason(parties, tmp_path):
    alice = parties.user_dir("alice")

    def pack(volume, **kw):
        crypt3d.pack(volume, keys=alice, user="alice", out=tmp_path / "x.3dv", **kw)

    with pytest.raises(crypt3d.Error, match="2 dimensions; a volume has 3"):
        pack(np.zeros((4, 4), np.uint8))
    with pytest.raises(crypt3d.Error, match="dtype int64 is not read"):
        pack(np.zeros((2, 2, 2), np.int64))
    with pytest.raises(crypt3d.Error, match="NaN"):
        pack(np.full((2, 2, 2), np.nan, np.float32))
    with pytest.raises(crypt3d.Error, match=r"shape \[3, 3\], not \(4, 4\)"):
        pack(np.zeros((2, 2, 2), np.uint8), affine=np.eye(3))
    sheared = np.eye(4)
    sheared[0, 1] = 0.5
    with pytest.raises(crypt3d.Error, match="not orthogonal"):
        pack(np.zeros((2, 2, 2), np.uint8), affine=sheared)
    with pytest.raises(crypt3d.Error, match="no-such.nii"):
        pack(tmp_path / "no-such.nii")
    with pytest.raises(ValueError, match="layout"):
        pack(np.zeros((2, 2, 2), np.uint8), layout="mixed")
    with pytest.raises(crypt3d.Error, match="transfer function"):
        pack(np.zeros((2, 2, 2), np.uint8), transfer_function="no-such-preset")
    # Another user's keys are refused before anything is read or written.
    with pytest.raises(crypt3d.Error, match="bob"):
        crypt3d.pack(np.zeros((2, 2, 2), np.uint8), keys=alice, user="bob", out=tmp_path / "y.3dv")
    assert not (tmp_path / "x.3dv").exists() and not (tmp_path / "y.3dv").exists()


def test_float64_strided_and_big_endian_arrays_are_taken(parties, tmp_path):
    alice = parties.user_dir("alice")
    vol = np.arange(5 * 6 * 7, dtype=np.float64).reshape(5, 6, 7)
    crypt3d.pack(vol[:, ::2, :], keys=alice, user="alice", out=tmp_path / "f.3dv")
    assert (tmp_path / "f.3dv").stat().st_size > 0
    # An existing output is refused unless forced.
    with pytest.raises(crypt3d.Error, match="f.3dv"):
        crypt3d.pack(vol, keys=alice, user="alice", out=tmp_path / "f.3dv")
    crypt3d.pack(vol, keys=alice, user="alice", out=tmp_path / "f.3dv", force=True)
    # The same values in either byte order make the same volume: the
    # header (all but the ciphertexts) and the view's framing agree.
    little = phantom(6).astype("<i2")
    big = little.astype(">i2")
    crypt3d.pack(little, keys=alice, user="alice", out=tmp_path / "le.3dv")
    crypt3d.pack(big, keys=alice, user="alice", out=tmp_path / "be.3dv")
    bob = crypt3d.User(parties.user_dir("bob"), "bob")
    crypt3d.PublicCloud(parties.public).store("le", tmp_path / "le.3dv", ["bob"])
    crypt3d.PublicCloud(parties.public).store("be", tmp_path / "be.3dv", ["bob"])
    images = []
    for name in ("le", "be"):
        request, pending = bob.request(volume=tmp_path / f"{name}.3dv", width=4, height=4)
        crypt3d.PublicCloud(parties.public).render(name, request, tmp_path / f"{name}.partial")
        crypt3d.PrivateCloud(parties.private).finish(tmp_path / f"{name}.partial",
                                                     tmp_path / f"{name}.image")
        images.append(bob.decrypt(pending, tmp_path / f"{name}.image"))
    assert images[0].any(), "nothing visible: the comparison would prove little"
    np.testing.assert_array_equal(images[0], images[1])


def test_bad_views_and_keys(parties, tmp_path):
    with pytest.raises(crypt3d.Error):
        crypt3d.User(parties.user_dir("alice"), "bob")
    bob = crypt3d.User(parties.user_dir("bob"), "bob")
    with pytest.raises(ValueError, match="not both"):
        bob.request()
    with pytest.raises(ValueError, match="view \"sideways\""):
        bob.request(extent=(1, 1, 1), view="sideways")
    with pytest.raises(ValueError, match="elevation 90"):
        bob.request(extent=(1, 1, 1), elevation=90.0)
    with pytest.raises(ValueError, match="width 0"):
        bob.request(extent=(1, 1, 1), width=0)
    with pytest.raises(ValueError, match="width × height"):
        bob.request(extent=(1, 1, 1), width=8192, height=8192)
    _, pending = bob.request(extent=(4, 4, 4), width=2, height=2)
    with pytest.raises(crypt3d.Error):
        bob.decrypt(pending, b"not an image")
    with pytest.raises(TypeError, match="bytes or a path"):
        bob.decrypt(pending, 42)
    with pytest.raises(ValueError, match="background"):
        bob.decrypt(pending, b"", background="mauve")
    with pytest.raises(crypt3d.Error, match="no-such"):
        crypt3d.Kma(tmp_path / "no-such")
    with pytest.raises(ValueError, match="profile"):
        crypt3d.Kma.init(tmp_path / "k", profile="tiny")
    with pytest.raises(crypt3d.Error, match="512"):
        crypt3d.Kma.init(tmp_path / "k", modulus_bits=512)
    with pytest.raises(crypt3d.Error, match="both clouds"):
        parties.kma.add_user("carol", tmp_path / "carol", str(parties.public), "https://x:1")


def test_revoked_users_are_refused(parties, tmp_path):
    kma = parties.kma
    kma.add_user("dave", tmp_path / "dave", str(parties.public), str(parties.private))
    alice = parties.user_dir("alice")
    # Uniform bright voxels are all hidden by the MRI preset: said, not fatal.
    with pytest.warns(UserWarning, match="leaves 0 of 27 voxels visible"):
        crypt3d.pack(np.full((3, 3, 3), 200, np.uint8), keys=alice, user="alice",
                     out=tmp_path / "d.3dv")
    crypt3d.PublicCloud(parties.public).store("for-dave", tmp_path / "d.3dv", ["dave"])
    dave = crypt3d.User(tmp_path / "dave", "dave")
    request, _ = dave.request(volume=tmp_path / "d.3dv", width=2, height=2)
    kma.revoke("dave", str(parties.public), str(parties.private))
    with pytest.raises(crypt3d.Error, match="revoked"):
        crypt3d.PublicCloud(parties.public).render("for-dave", request, tmp_path / "d.partial")
