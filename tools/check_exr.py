#!/usr/bin/env python3
"""Checks an EXR written by pathlog with independent readers.

    python3 tools/check_exr.py IMAGE.exr EXPECTED.json [--require-oiio]

EXPECTED.json: {"width": W, "height": H, "channels": {"name.R": [W*H values, row-major], ...},
"attributes": {"key": "string value", ...}, "tolerance": 0.0}. Every listed channel must be
present with these values (|got - want| <= tolerance * max(1, |want|)), the image must have
exactly the listed channels, and every listed attribute must be a string attribute with this
value. Readers: the `OpenEXR` pip package (required), `OpenImageIO` when importable (required
with --require-oiio). Exit status: 0 ok, 1 mismatch, 3 OpenEXR (or OpenImageIO with
--require-oiio) is not installed.
"""

import json
import sys


def fail(msg):
    print(f"check_exr: {msg}", file=sys.stderr)
    sys.exit(1)


def close(got, want, tol):
    return abs(got - want) <= tol * max(1.0, abs(want))


def check_values(reader, name, flat, want, tol):
    if len(flat) != len(want):
        fail(f"{reader}: channel {name} has {len(flat)} values, expected {len(want)}")
    for i, (g, w) in enumerate(zip(flat, want)):
        if not close(float(g), float(w), tol):
            fail(f"{reader}: channel {name} value {i}: got {g}, expected {w}")


def with_openexr(path, exp):
    import OpenEXR

    f = OpenEXR.File(path, separate_channels=True)
    h = f.header()
    (x0, y0), (x1, y1) = h["dataWindow"]
    w, hh = int(x1 - x0 + 1), int(y1 - y0 + 1)
    if (w, hh) != (exp["width"], exp["height"]):
        fail(f"OpenEXR: size {w}x{hh}, expected {exp['width']}x{exp['height']}")
    chans = f.channels()
    if sorted(chans) != sorted(exp["channels"]):
        fail(f"OpenEXR: channels {sorted(chans)}, expected {sorted(exp['channels'])}")
    for name, want in exp["channels"].items():
        check_values("OpenEXR", name, chans[name].pixels.reshape(-1).tolist(), want, exp["tol"])
    for k, v in exp["attributes"].items():
        got = h.get(k)
        if isinstance(got, bytes):
            got = got.decode("utf-8")
        if got != v:
            fail(f"OpenEXR: attribute {k} = {got!r}, expected {v!r}")


def with_oiio(path, exp):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        fail(f"OpenImageIO cannot open {path}: {oiio.geterror()}")
    spec = inp.spec()
    if (spec.width, spec.height) != (exp["width"], exp["height"]):
        fail(f"OpenImageIO: size {spec.width}x{spec.height}")
    names = list(spec.channelnames)
    if sorted(names) != sorted(exp["channels"]):
        fail(f"OpenImageIO: channels {names}, expected {sorted(exp['channels'])}")
    pixels = inp.read_image("float")
    inp.close()
    for name, want in exp["channels"].items():
        c = names.index(name)
        check_values("OpenImageIO", name, pixels[:, :, c].reshape(-1).tolist(), want, exp["tol"])
    for k, v in exp["attributes"].items():
        got = spec.getattribute(k)
        if got != v:
            fail(f"OpenImageIO: attribute {k} = {got!r}, expected {v!r}")


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    require_oiio = "--require-oiio" in sys.argv
    if len(args) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    path, expected = args
    with open(expected, encoding="utf-8") as f:
        exp = json.load(f)
    exp["tol"] = float(exp.get("tolerance", 0.0))
    exp.setdefault("attributes", {})
    try:
        import OpenEXR  # noqa: F401
    except ImportError:
        print("check_exr: the OpenEXR python module is not installed", file=sys.stderr)
        sys.exit(3)
    readers = ["OpenEXR"]
    with_openexr(path, exp)
    try:
        import OpenImageIO  # noqa: F401
    except ImportError:
        if require_oiio:
            print("check_exr: the OpenImageIO python module is not installed", file=sys.stderr)
            sys.exit(3)
    else:
        with_oiio(path, exp)
        readers.append("OpenImageIO")
    print(f"ok: {path} ({len(exp['channels'])} channels) read by {', '.join(readers)}")


if __name__ == "__main__":
    main()
