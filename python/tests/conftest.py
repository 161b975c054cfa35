"""Shared fixtures: the 3dcrypt binary (the CLI side of every comparison)
and a file-flow deployment (KMA, both clouds, alice the owner and bob the
viewer) made through the Python module itself."""

import os
import pathlib
import subprocess

import pytest

import crypt3d

REPO = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def cli():
    """Runs `3dcrypt ARGS...` (CRYPT3D_BIN, else the workspace's debug
    build), failing the test with its stderr when it fails."""
    exe = pathlib.Path(os.environ.get("CRYPT3D_BIN", REPO / "target" / "debug" / "3dcrypt"))
    if not exe.is_file():
        pytest.fail(f"{exe} is missing: build it with `cargo build -p crypt3d-cli` "
                    "or name it in CRYPT3D_BIN")

    def run(*args):
        p = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True)
        if p.returncode != 0:
            pytest.fail(f"3dcrypt {' '.join(map(str, args))} failed:\n{p.stderr}")
        return p

    run.exe = exe
    return run


class Parties:
    """The directories of a deployment, and its KMA."""

    def __init__(self, root: pathlib.Path):
        self.root = root
        self.kma = crypt3d.Kma.init(root / "kma", modulus_bits=1024, safe_primes=False)
        self.public = root / "public"
        self.private = root / "private"
        for user in ("alice", "bob"):
            self.kma.add_user(user, self.user_dir(user), str(self.public), str(self.private))

    def user_dir(self, user: str) -> pathlib.Path:
        return self.root / "users" / user


@pytest.fixture(scope="module")
def parties(tmp_path_factory):
    return Parties(tmp_path_factory.mktemp("deployment"))
