"""The package as installed: its type stubs cover the module, and the
README's example runs."""

import ast
import os
import pathlib
import subprocess
import sys

import crypt3d

HERE = pathlib.Path(__file__).resolve().parent


def stubbed():
    """Names (and, for classes, public members) the installed stubs declare."""
    stubs = pathlib.Path(crypt3d.__file__).with_name("crypt3d.pyi")
    if not stubs.is_file():
        stubs = pathlib.Path(crypt3d.__file__).parent / "__init__.pyi"
    assert stubs.is_file(), f"no type stubs next to {crypt3d.__file__}"
    assert (stubs.parent / "py.typed").is_file(), "the package does not say it is typed"
    tree = ast.parse(stubs.read_text())
    names = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            names[node.name] = {
                n.name for n in node.body
                if isinstance(n, ast.FunctionDef) and not n.name.startswith("_")
            }
        elif isinstance(node, ast.FunctionDef):
            names[node.name] = None
    return names


def test_the_stubs_declare_every_public_name_and_member():
    stubs = stubbed()
    public = {n for n in dir(crypt3d) if not n.startswith("_") and n != "crypt3d"}
    assert public == set(stubs), f"module {sorted(public)} vs stubs {sorted(stubs)}"
    for name, members in stubs.items():
        if members is None:
            continue
        actual = {m for m in dir(getattr(crypt3d, name)) if not m.startswith("_")}
        if issubclass(getattr(crypt3d, name), BaseException):
            actual -= set(dir(Exception))
        assert actual == members, f"{name}: module {sorted(actual)} vs stubs {sorted(members)}"


def test_the_readme_example_draws_its_figure(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    p = subprocess.run([sys.executable, str(HERE.parent / "examples" / "nibabel_view.py"),
                        "--out", str(tmp_path), "--side", "10", "--width", "16"], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    png = tmp_path / "view.png"
    assert png.stat().st_size > 1000, p.stdout
    from PIL import Image
    pixels = __import__("numpy").asarray(Image.open(png))
    assert pixels.std() > 0, "the figure is blank"
