"""Privacy-preserving volume rendering (3DCrypt): each party over its
directory, with the key files of the `3dcrypt` command; numpy arrays in
(a volume and its affine) and out (the image)."""

import os
import pathlib
from typing import Callable, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

StrPath = Union[str, "os.PathLike[str]"]
BytesOrPath = Union[bytes, StrPath]
Progress = Optional[Callable[[int, int], None]]
"""Called as ``progress(done, total)`` at most every 0.2 s and at the end;
an exception it raises stops the calls and is raised once the work
returns."""
Background = Union[str, Tuple[int, int, int], None]
"""``"black"`` (the default), ``"white"``, ``"none"`` (straight-alpha RGBA),
``"#rrggbb"`` or ``(r, g, b)``."""

class Error(Exception):
    """A refusal or failure of the 3DCrypt libraries: one line naming what
    was refused and, where there is one, the fix."""

class Kma:
    """The Key Management Authority: params, users, revocation."""

    def __init__(self, dir: StrPath) -> None:
        """Opens the KMA initialised in ``dir``."""
    @staticmethod
    def init(
        dir: StrPath,
        *,
        modulus_bits: int = 2048,
        profile: str = "full",
        safe_primes: bool = True,
    ) -> "Kma":
        """Initialises a KMA in the new directory ``dir``: ``modulus_bits``
        1024, 2048 or 3072; ``profile`` ``"full"``, ``"half"`` or
        ``"short"``."""
    @property
    def dir(self) -> pathlib.Path:
        """The KMA's directory."""
    def add_user(
        self,
        user: str,
        user_dir: StrPath,
        public: str,
        private: Optional[str] = None,
        *,
        reenrol: bool = False,
    ) -> None:
        """Enrols ``user``: its keys into ``user_dir``, its server shares to
        the clouds (both directories, or both ``https://`` URLs).
        ``reenrol`` enrols a revoked id again (fresh keys, no grants)."""
    def revoke(self, user: str, public: str, private: str) -> None:
        """Revokes ``user`` at both clouds; nothing is re-encrypted."""

def pack(
    volume: Union[StrPath, npt.ArrayLike, "object"],
    *,
    keys: StrPath,
    user: str,
    out: StrPath,
    affine: Optional[npt.ArrayLike] = None,
    layout: str = "per-voxel",
    transfer_function: Optional[str] = None,
    shading: bool = True,
    crop: bool = False,
    direct: bool = False,
    force: bool = False,
    progress: Progress = None,
) -> list[str]:
    """Reads, classifies, shades and encrypts a volume for owner ``user``
    into the volume file ``out``.

    ``volume``: a path (NIfTI, NRRD, DICOM, raw with a JSON sidecar), a
    nibabel image (its ``dataobj`` and ``affine``), or a 3-D array indexed
    ``[x, y, z]`` (uint8, uint16, int8, int16, float32 or float64) with its
    4×4 voxel-to-RAS ``affine``. ``layout``: ``"per-voxel"`` (confidential)
    or ``"shared"`` (the paper's; leaks plaintext differences, and warns).
    ``direct``: under a trusted writer's keys. An existing ``out`` is
    refused unless ``force``. Returns the notes (what was assumed or
    cropped); warnings are ``UserWarning``s."""

class PublicCloud:
    """The public cloud's directory: Volume Store, Key Store, ray casting."""

    def __init__(self, dir: StrPath) -> None: ...
    def store(
        self,
        name: str,
        file: StrPath,
        allow: Sequence[str] = (),
        *,
        replace: bool = False,
        progress: Progress = None,
    ) -> list[str]:
        """Stores the packed volume ``file`` as ``name`` (re-encrypted);
        returns who may render it (its owner and ``allow``)."""
    def render(
        self, name: str, request: BytesOrPath, out: StrPath, *, progress: Progress = None
    ) -> int:
        """Ray-casts the request on volume ``name`` into the partial render
        ``out``; returns its bytes."""
    def predecrypt(self, pixels: BytesOrPath, out: StrPath) -> int:
        """Pre-decrypts a per-pixel render's pixels into ``out``."""

class PrivateCloud:
    """The private cloud's directory: opacity trapdoors, compositing."""

    def __init__(self, dir: StrPath) -> None: ...
    def finish(
        self,
        partial: StrPath,
        out: StrPath,
        pixels_out: Optional[StrPath] = None,
        *,
        progress: Progress = None,
    ) -> None:
        """Composites the partial render into the encrypted image ``out``
        (and, for a per-pixel render, its pixels into ``pixels_out``)."""

class Pending:
    """What a user keeps between a request and its image (secret: the
    permutation seed; its repr shows none of it)."""

    @property
    def user(self) -> str: ...
    @property
    def size(self) -> Tuple[int, int]:
        """The image's ``(width, height)``."""
    def save(self, path: StrPath) -> None:
        """Saves it owner-only, as ``3dcrypt request --pending`` does."""
    @staticmethod
    def load(path: StrPath, keys: StrPath) -> "Pending": ...

class User:
    """An image user: its key directory and id."""

    def __init__(self, keys: StrPath, user: str) -> None: ...
    @property
    def user(self) -> str: ...
    def request(
        self,
        *,
        volume: Optional[StrPath] = None,
        extent: Optional[Tuple[float, float, float]] = None,
        width: int = 256,
        height: int = 256,
        view: str = "anterior",
        azimuth: float = 0.0,
        elevation: float = 0.0,
        distance: Optional[float] = None,
        fov: float = ...,
        ortho: Optional[float] = None,
        step: float = 1.0,
        colour_predecryption: str = "per-sample",
    ) -> Tuple[bytes, Pending]:
        """A render request for the public cloud and what to keep until its
        image comes back; framed on the volume file ``volume`` (its header
        only) or a physical ``extent``. ``view``: anterior, posterior,
        left, right, superior or inferior."""
    def decrypt(
        self,
        pending: Pending,
        image: BytesOrPath,
        pixels: Optional[BytesOrPath] = None,
        *,
        background: Background = None,
    ) -> npt.NDArray[np.uint8]:
        """The image: ``(height, width, 3)`` RGB over an opaque background,
        ``(height, width, 4)`` straight-alpha RGBA over ``"none"``."""

class Client:
    """A user's mTLS client of the two servers."""

    def __init__(self, keys: StrPath, public: str, private: Optional[str] = None) -> None: ...
    @property
    def user(self) -> str: ...
    def volumes(self) -> list[dict]:
        """The volumes this user may render: name, owner, dims, spacing,
        orientation, layout, modulus_bits."""
    def upload(
        self,
        name: str,
        file: StrPath,
        allow: Sequence[str] = (),
        *,
        replace: bool = False,
        progress: Progress = None,
    ) -> list[str]:
        """Uploads a packed volume; returns who may render it."""
    def view(
        self,
        name: str,
        *,
        width: int = 256,
        height: int = 256,
        view: str = "anterior",
        azimuth: float = 0.0,
        elevation: float = 0.0,
        distance: Optional[float] = None,
        fov: float = ...,
        ortho: Optional[float] = None,
        step: float = 1.0,
        colour_predecryption: Optional[str] = None,
        background: Background = None,
        progress: Progress = None,
    ) -> npt.NDArray[np.uint8]:
        """Renders a view of volume ``name`` through both clouds and
        decrypts it here, as ``User.decrypt`` returns it."""
