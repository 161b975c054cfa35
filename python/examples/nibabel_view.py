"""A nibabel image → an encrypted volume → a view rendered on ciphertexts
→ a matplotlib figure. Every party runs here over its own directory under
OUT (default ./crypt3d-example); in a deployment each runs on its own
machine, and the two clouds are servers (crypt3d.Client).

    python examples/nibabel_view.py [IMAGE.nii.gz] [--out DIR] [--side N] [--width W]
"""

import argparse
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import nibabel as nib
import numpy as np

import crypt3d

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("image", nargs="?", help="a NIfTI file (default: a made-up head)")
parser.add_argument("--out", default="crypt3d-example", type=pathlib.Path)
parser.add_argument("--side", default=24, type=int, help="the made-up head's voxels per side")
parser.add_argument("--width", default=64, type=int, help="the view's pixels per side")
args = parser.parse_args()

# The image: a file, or a small ellipsoid "head" with a bright core.
if args.image:
    img = nib.load(args.image)
else:
    x, y, z = np.meshgrid(*[np.linspace(-1, 1, args.side)] * 3, indexing="ij")
    head = ((x / 0.8) ** 2 + (y / 0.9) ** 2 + z**2 < 0.9) * 400.0
    head += ((x - 0.2) ** 2 + y**2 + (z - 0.3) ** 2 < 0.08) * 800.0
    img = nib.Nifti1Image(head.astype(np.float32), np.diag([1.2, 1.2, 1.5, 1.0]))

out = args.out
out.mkdir(parents=True, exist_ok=True)
# The KMA (1024-bit keys for a quick trial; deployments keep the default
# 2048) enrols the owner and a viewer at both clouds.
kma = crypt3d.Kma.init(out / "kma", modulus_bits=1024, safe_primes=False)
public, private = out / "public", out / "private"
for user in ("alice", "bob"):
    kma.add_user(user, out / "users" / user, str(public), str(private))

# alice encrypts the image (the per-voxel layout: confidential) and the
# public cloud stores it for bob.
volume_file = out / "head.3dv"
crypt3d.pack(img, keys=out / "users" / "alice", user="alice", out=volume_file,
             transfer_function="mri-head")
crypt3d.PublicCloud(public).store("head", volume_file, ["bob"])

# bob asks for a view; the public cloud ray-casts it on ciphertexts, the
# private cloud composites it, and only bob can decrypt the image.
bob = crypt3d.User(out / "users" / "bob", "bob")
request, pending = bob.request(volume=volume_file, width=args.width, height=args.width, view="left",
                               azimuth=30.0)
crypt3d.PublicCloud(public).render("head", request, out / "head.partial")
crypt3d.PrivateCloud(private).finish(out / "head.partial", out / "head.image")
picture = bob.decrypt(pending, out / "head.image")

fig, ax = plt.subplots(figsize=(4, 4))
ax.imshow(picture)
ax.set_title("decrypted by bob")
ax.axis("off")
fig.savefig(out / "view.png", dpi=100, bbox_inches="tight")
print(f"{picture.shape[1]}x{picture.shape[0]} view written to {out / 'view.png'}")
