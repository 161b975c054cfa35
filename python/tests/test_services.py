"""The two servers from Python: enrol over mTLS, upload, list and view
with the same key files as the CLI, bit-exact against the file flow."""

import subprocess
import time

import numpy as np
import pytest

import crypt3d

from test_flow import AFFINE, phantom


def serve(cli, root, cloud, *extra):
    ready = root / f"{cloud}.url"
    log = open(root / f"{cloud}.log", "w")
    p = subprocess.Popen(
        [str(cli.exe), "serve", cloud, "--dir", str(root / cloud), "--listen", "127.0.0.1:0",
         "--ready-file", str(ready), *map(str, extra)],
        stdout=subprocess.DEVNULL, stderr=log)
    deadline = time.monotonic() + 30
    while not ready.exists():
        if p.poll() is not None or time.monotonic() > deadline:
            p.kill()
            pytest.fail(f"the {cloud} cloud did not start: {(root / f'{cloud}.log').read_text()}")
        time.sleep(0.05)
    return p, ready.read_text().strip()


@pytest.fixture(scope="module")
def servers(cli, tmp_path_factory):
    root = tmp_path_factory.mktemp("servers")
    kma = crypt3d.Kma.init(root / "kma", modulus_bits=1024, safe_primes=False)
    for cloud in ("public", "private"):
        cli("kma", "server", cloud, "--dir", root / "kma", "--out", root / cloud)
    public, public_url = serve(cli, root, "public")
    private, private_url = serve(cli, root, "private", "--public", public_url)
    try:
        for user in ("alice", "bob"):
            kma.add_user(user, root / "users" / user, public_url, private_url)
        yield root, kma, public_url, private_url
    finally:
        for p in (private, public):
            p.terminate()
            p.wait(timeout=30)


def test_upload_list_view_and_revoke_over_https(servers, parties, tmp_path):
    root, kma, public_url, private_url = servers
    alice_keys, bob_keys = root / "users" / "alice", root / "users" / "bob"
    crypt3d.pack(phantom(), affine=AFFINE, keys=alice_keys, user="alice", out=tmp_path / "v.3dv")
    alice = crypt3d.Client(alice_keys, public_url)
    assert alice.user == "alice"
    sent = []
    assert alice.upload("ball", tmp_path / "v.3dv", ["bob"],
                        progress=lambda d, t: sent.append((d, t))) == ["alice", "bob"]
    assert sent and sent[-1][0] == sent[-1][1] == (tmp_path / "v.3dv").stat().st_size

    bob = crypt3d.Client(bob_keys, public_url, private_url)
    (entry,) = bob.volumes()
    assert entry["name"] == "ball" and entry["owner"] == "alice"
    assert list(entry["dims"]) == [10, 10, 10] and entry["layout"] == "per-voxel"
    assert list(entry["spacing"]) == [1.5, 1.0, 2.0]

    seen = []
    image = bob.view("ball", width=12, height=10, view="left", azimuth=20.0,
                     progress=lambda d, t: seen.append((d, t)))
    assert image.shape == (10, 12, 3) and image.any() and seen

    # The file flow's image of the same volume and view (another KMA, the
    # same plaintext pipeline): bit for bit the same.
    parties_alice = parties.user_dir("alice")
    crypt3d.pack(phantom(), affine=AFFINE, keys=parties_alice, user="alice",
                 out=tmp_path / "f.3dv")
    crypt3d.PublicCloud(parties.public).store("ball-files", tmp_path / "f.3dv", ["bob"])
    user = crypt3d.User(parties.user_dir("bob"), "bob")
    request, pending = user.request(volume=tmp_path / "f.3dv", width=12, height=10,
                                    view="left", azimuth=20.0, colour_predecryption="per-pixel")
    public = crypt3d.PublicCloud(parties.public)
    public.render("ball-files", request, tmp_path / "f.partial")
    crypt3d.PrivateCloud(parties.private).finish(tmp_path / "f.partial", tmp_path / "f.image",
                                                 tmp_path / "f.pixels")
    public.predecrypt(tmp_path / "f.pixels", tmp_path / "f.pre")
    np.testing.assert_array_equal(image, user.decrypt(pending, tmp_path / "f.image",
                                                      tmp_path / "f.pre"))

    with pytest.raises(crypt3d.Error, match="may not render a volume"):
        bob.view("no-such", width=4, height=4)
    kma.revoke("bob", public_url, private_url)
    with pytest.raises(crypt3d.Error, match="revoked"):
        bob.view("ball", width=4, height=4)
