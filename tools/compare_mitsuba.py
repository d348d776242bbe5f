#!/usr/bin/env python3
"""Benchmark and validate pathlog against Mitsuba 3 on the same scene file.

Renders a scene (default fixtures/cbox.xml) with

  * pathlog (`target/release/pathlog render`), once logging (the default mode) and once
    with `--no-log`,
  * Mitsuba 3 `scalar_rgb` and `llvm_ad_rgb` (a variant that fails to load is skipped with
    the reason),

at the same resolution, spp and max depth, for several max depths, in one run; and reports

  * samples/s of each renderer (wall time of the render itself, see "What is timed") and the
    ratios pathlog / Mitsuba,
  * the logging overhead (time with log / time with --no-log - 1),
  * per max depth, the relative difference of the mean colour (R, G, B and Rec.709
    luminance) of each renderer against a high-spp Mitsuba reference, with the 1-sigma noise
    of that difference,
  * per-pixel RMSE of each renderer against the same reference,
  * the issue's goals: mean within 1 % of Mitsuba at every depth, faster than scalar_rgb,
    logging overhead under 10 %.

The reference is cached under target/mitsuba-ref/, keyed by a hash of the scene (with its
includes and meshes), resolution, reference spp and max depth.

What is timed
  pathlog:  the "render_seconds" of the JSON line `pathlog render --json` prints last (and
            its "samples_per_second"); if absent, the wall time of the whole process.
  Mitsuba:  `mi.render(...)` plus reading the image back into numpy, in a worker process
            per variant. Scene loading is timed separately and excluded. For llvm_ad_rgb the
            first render (tracing + LLVM JIT compilation) is a warm-up; the timed render is a
            second, identical call that hits the kernel cache.

Run `tools/compare_mitsuba.py --help` for the options; tools/README.md has the setup.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = REPO / "fixtures" / "cbox.xml"
DEFAULT_PATHLOG = REPO / "target" / "release" / "pathlog"
REF_DIR = REPO / "target" / "mitsuba-ref"
WORK_DIR = REPO / "target" / "compare-mitsuba"
VARIANTS = ("scalar_rgb", "llvm_ad_rgb")
REF_SEED_BASE = 1_000_003  # reference seeds never overlap the benchmark's
LUMA = (0.212671, 0.715160, 0.072169)  # Rec.709 / sRGB luminance, as mi.luminance
GOAL_MEAN = 0.01
GOAL_OVERHEAD = 0.10


class Failure(Exception):
    """A clear, expected failure: printed without a traceback."""


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# Scene preparation for Mitsuba: includes inlined, pathlog's `lpe_label` removed, mesh paths
# made absolute, and the benchmark's resolution / spp / max depth / box filter written in.
# --------------------------------------------------------------------------------------------


def expand_scene(path: Path, stack: tuple = ()) -> tuple[ET.Element, list[Path]]:
    """The <scene> root of `path` with every <include> replaced by the included file's
    children (recursively), every `lpe_label` string property removed and every
    `filename` made absolute. Returns (root, files read: xml and meshes)."""
    path = path.resolve()
    if path in stack:
        raise Failure(f"{path}: recursive include")
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise Failure(f"cannot read scene {path}: {e}") from None
    files = [path]
    base = path.parent

    def walk(elem: ET.Element) -> None:
        new_children = []
        for child in list(elem):
            if child.tag == "include":
                inc = base / child.get("filename", "")
                inc_root, inc_files = expand_scene(inc, stack + (path,))
                files.extend(inc_files)
                new_children.extend(list(inc_root))
                continue
            if child.tag == "string" and child.get("name") == "lpe_label":
                continue  # pathlog extension; Mitsuba rejects unreferenced properties
            if child.tag == "string" and child.get("name") == "filename":
                value = child.get("value", "")
                if "$" not in value and not os.path.isabs(value):
                    child.set("value", str((base / value).resolve()))
                if "$" not in value:
                    files.append(Path(child.get("value")))
            walk(child)
            new_children.append(child)
        for c in list(elem):
            elem.remove(c)
        elem.extend(new_children)

    walk(root)
    return root, files


def scene_hash(root: ET.Element, files: list[Path], defines: list[tuple[str, str]]) -> str:
    h = hashlib.sha256()
    h.update(ET.tostring(root))
    for f in files:
        h.update(str(f).encode())
        try:
            h.update(f.read_bytes())
        except OSError:
            h.update(b"<missing>")
    for k, v in defines:
        h.update(f"-D{k}={v}".encode())
    return h.hexdigest()


def _set_prop(parent: ET.Element, tag: str, name: str, value: str) -> None:
    for c in parent:
        if c.get("name") == name and c.tag in ("integer", "float", "string", "boolean"):
            c.tag = tag
            c.set("value", value)
            return
    ET.SubElement(parent, tag, {"name": name, "value": value})


def configure_for_mitsuba(root: ET.Element, width: int, height: int, spp: int, depth: int) -> tuple[ET.Element, list[str]]:
    """A copy of `root` with the film size, sample count, max depth and a box filter set.
    Returns (root, notes about what was changed beyond the numbers)."""
    root = copy.deepcopy(root)
    notes = []
    sensors = [e for e in root if e.tag == "sensor"]
    if len(sensors) != 1:
        raise Failure(f"expected exactly one <sensor>, found {len(sensors)}")
    sensor = sensors[0]
    film = sensor.find("film")
    if film is None:
        film = ET.SubElement(sensor, "film", {"type": "hdrfilm"})
    _set_prop(film, "integer", "width", str(width))
    _set_prop(film, "integer", "height", str(height))
    rf = film.find("rfilter")
    if rf is None or rf.get("type") != "box":
        if rf is not None:
            film.remove(rf)
        notes.append("Mitsuba's reconstruction filter set to box (pathlog always uses box)")
        ET.SubElement(film, "rfilter", {"type": "box"})
    sampler = sensor.find("sampler")
    if sampler is None:
        sampler = ET.SubElement(sensor, "sampler", {"type": "independent"})
    _set_prop(sampler, "integer", "sample_count", str(spp))
    integrators = [e for e in root if e.tag == "integrator"]
    if not integrators:
        integ = ET.SubElement(root, "integrator", {"type": "path"})
    else:
        integ = integrators[0]
    _set_prop(integ, "integer", "max_depth", str(depth))
    return root, notes


# --------------------------------------------------------------------------------------------
# Mitsuba worker (runs in a subprocess per variant so that a crashing backend only skips it)
# --------------------------------------------------------------------------------------------


def worker_main(spec_path: str) -> int:
    spec = json.loads(Path(spec_path).read_text())
    result = {"ok": False}
    out = Path(spec["result"])

    def save():
        out.write_text(json.dumps(result))

    try:
        import numpy as np
        import mitsuba as mi
        import drjit as dr
    except Exception as e:  # noqa: BLE001
        result["error"] = f"cannot import mitsuba/numpy: {e}"
        save()
        return 1
    variant = spec["variant"]
    try:
        mi.set_variant(variant)
    except Exception as e:  # noqa: BLE001
        result["error"] = f"mi.set_variant({variant!r}) failed: {e}"
        save()
        return 1
    result["mitsuba_version"] = mi.__version__
    if spec.get("threads"):
        dr.set_thread_count(int(spec["threads"]))
    result["threads"] = int(dr.thread_count())
    defines = dict(spec.get("defines", []))
    jobs = []
    for job in spec["jobs"]:
        try:
            t0 = time.perf_counter()
            scene = mi.load_file(job["xml"], **defines)
            load_s = time.perf_counter() - t0
            film = scene.sensors()[0].film()
            w, h = (int(v) for v in film.size())
            rec = {"depth": job["depth"], "load_seconds": load_s, "width": w, "height": h}
            if spec["mode"] == "bench":
                spp, seed = job["spp"], job["seed"]

                def render_once():
                    t = time.perf_counter()
                    img = np.array(mi.render(scene, spp=spp, seed=seed), dtype=np.float64)
                    return img, time.perf_counter() - t

                if variant.startswith(("llvm", "cuda")):
                    _, first = render_once()
                    rec["first_render_seconds"] = first  # includes tracing + JIT
                img, secs = render_once()
                rec["render_seconds"] = secs
                rec["samples"] = w * h * spp
                rec["samples_per_second"] = w * h * spp / secs
            else:  # reference: chunks of spp with distinct seeds, averaged by spp
                total = job["spp"]
                chunk = job["chunk_spp"]
                acc, done, i = None, 0, 0
                t = time.perf_counter()
                while done < total:
                    n = min(chunk, total - done)
                    img = np.array(mi.render(scene, spp=n, seed=job["seed"] + i), dtype=np.float64)
                    acc = img * n if acc is None else acc + img * n
                    done += n
                    i += 1
                    el = time.perf_counter() - t
                    log(f"    reference {variant} depth {job['depth']}: {done}/{total} spp, "
                        f"{el:.0f} s, eta {el / done * (total - done):.0f} s")
                img = acc / total
                rec["render_seconds"] = time.perf_counter() - t
                rec["samples_per_second"] = w * h * total / rec["render_seconds"]
            img = img[..., :3]
            np.save(job["npy"], img.astype(np.float32))
            rec["npy"] = job["npy"]
            jobs.append(rec)
        except Exception as e:  # noqa: BLE001
            result["error"] = f"depth {job['depth']}: {type(e).__name__}: {e}"
            result["jobs"] = jobs
            save()
            return 1
    result["ok"] = True
    result["jobs"] = jobs
    save()
    return 0


def run_worker(variant: str, mode: str, jobs: list[dict], args, work: Path) -> dict:
    """Runs a Mitsuba worker; returns its result dict ({"ok": False, "error": ...} on any
    failure, including a crash of the process)."""
    tag = f"{variant}-{mode}"
    spec = {
        "variant": variant,
        "mode": mode,
        "jobs": jobs,
        "threads": args.threads,
        "defines": args.define,
        "result": str(work / f"{tag}-result.json"),
    }
    spec_path = work / f"{tag}-spec.json"
    spec_path.write_text(json.dumps(spec))
    Path(spec["result"]).unlink(missing_ok=True)
    env = dict(os.environ)
    if args.llvm_lib:
        env["DRJIT_LIBLLVM_PATH"] = args.llvm_lib
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--_worker", str(spec_path)],
        env=env,
        stdout=subprocess.PIPE,  # Mitsuba's log; its tail is shown if the worker fails
        stderr=None,  # progress of the reference renders, crash messages
        text=True,
    )
    res_path = Path(spec["result"])
    res = json.loads(res_path.read_text()) if res_path.exists() else {"ok": False}
    if proc.returncode != 0 and not res.get("error"):
        if proc.returncode < 0:
            try:
                sig = signal.Signals(-proc.returncode).name
            except ValueError:
                sig = str(-proc.returncode)
            why = f"the worker process died with {sig}"
        else:
            why = f"the worker process exited with status {proc.returncode}"
        res["error"] = why
    if not res.get("ok"):
        tail = "\n".join(proc.stdout.strip().splitlines()[-8:])
        res["output_tail"] = tail
        if variant.startswith("llvm"):
            res["hint"] = (
                "llvm_ad_rgb needs an LLVM that works on this CPU: `apt-get install -y "
                "libllvm19` (or set DRJIT_LIBLLVM_PATH / --llvm-lib to a libLLVM.so >= 19)"
            )
    return res


# --------------------------------------------------------------------------------------------
# pathlog
# --------------------------------------------------------------------------------------------


def ensure_pathlog(path: Path, build: bool) -> Path:
    if path.exists() and not build:
        return path
    if path != DEFAULT_PATHLOG and not build:
        raise Failure(f"pathlog binary {path} does not exist")
    log("building pathlog: cargo build --release")
    r = subprocess.run(["cargo", "build", "--release"], cwd=REPO)
    if r.returncode != 0 or not path.exists():
        raise Failure(f"`cargo build --release` failed (status {r.returncode}); cannot run pathlog")
    return path


def read_exr_rgb(path: Path):
    import numpy as np

    try:
        import OpenEXR  # pip install OpenEXR (>= 3.3: the File API)

        with OpenEXR.File(str(path), separate_channels=True) as f:
            ch = f.channels()
            missing = [c for c in "RGB" if c not in ch]
            if missing:
                raise Failure(f"{path}: no channel(s) {missing} (has {sorted(ch)})")
            return np.stack([np.asarray(ch[c].pixels, dtype=np.float64) for c in "RGB"], axis=-1)
    except ImportError:
        pass
    import mitsuba as mi  # fallback: Mitsuba's own EXR reader

    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    bmp = mi.Bitmap(str(path))
    names = [bmp.struct_()[i].name for i in range(bmp.channel_count())]
    arr = np.array(bmp, dtype=np.float64).reshape(bmp.height(), bmp.width(), -1)
    try:
        return arr[..., [names.index(c) for c in "RGB"]]
    except ValueError:
        raise Failure(f"{path}: no R, G, B channels (has {names})") from None


def run_pathlog(binary: Path, scene: Path, depth: int, args, work: Path, with_log: bool) -> dict:
    tag = f"d{depth}-{'log' if with_log else 'nolog'}"
    beauty = work / f"pathlog-{tag}.exr"
    plog = work / f"pathlog-{tag}.plog"
    beauty.unlink(missing_ok=True)
    # Untimed: a log renamed over an old one frees the old file's blocks inside the rename
    # (~15 ms for 17 MB on ext4 with online discard), a cost of replacing a file, not of
    # logging (see tools/log_overhead.py).
    plog.unlink(missing_ok=True)
    cmd = [
        str(binary), "render", str(scene),
        "--beauty", str(beauty),
        "--spp", str(args.spp),
        "--max-depth", str(depth),
        "--seed", str(args.seed),
        "--width", str(args.width),
        "--height", str(args.height),
        "--json",
    ]
    if args.threads:
        cmd += ["--threads", str(args.threads)]
    cmd += ["--out", str(plog)] if with_log else ["--no-log"]
    for k, v in args.define:
        cmd += ["-D", f"{k}={v}"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        err = "\n    ".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
        raise Failure(
            f"pathlog render failed (exit status {proc.returncode}):\n  $ {' '.join(cmd)}\n    {err}\n"
            "(use --mitsuba-only to run the Mitsuba side alone)"
        )
    info = None
    for line in reversed(proc.stdout.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                info = json.loads(line)
                break
            except json.JSONDecodeError:
                pass
    rec = {"cmd": cmd, "process_seconds": wall, "json": info}
    samples = args.width * args.height * args.spp
    if info and isinstance(info.get("render_seconds"), (int, float)) and info["render_seconds"] > 0:
        rec["render_seconds"] = float(info["render_seconds"])
        rec["timed"] = "render_seconds from pathlog --json"
    else:
        rec["render_seconds"] = wall
        rec["timed"] = "wall time of the pathlog process (no render_seconds in its --json line)"
    if info and isinstance(info.get("samples_per_second"), (int, float)):
        rec["samples_per_second"] = float(info["samples_per_second"])
    else:
        rec["samples_per_second"] = samples / rec["render_seconds"]
    if not beauty.exists():
        raise Failure(f"pathlog render exited 0 but wrote no beauty image {beauty}:\n  $ {' '.join(cmd)}")
    img = read_exr_rgb(beauty)
    if img.shape[:2] != (args.height, args.width):
        raise Failure(f"{beauty}: image is {img.shape[1]}x{img.shape[0]}, expected {args.width}x{args.height}")
    rec["image"] = img
    if with_log and plog.exists():
        rec["log_bytes"] = plog.stat().st_size
    return rec


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------


def compare(img, ref) -> dict:
    """Mean colour, its relative difference to the reference (with the 1-sigma noise of that
    difference, from the spread of per-pixel differences), and per-pixel RMSE."""
    import numpy as np

    luma = np.array(LUMA)
    n = img.shape[0] * img.shape[1]
    mean = img.reshape(-1, 3).mean(axis=0)
    rmean = ref.reshape(-1, 3).mean(axis=0)
    diff = (img - ref).reshape(-1, 3)
    y, ry = float(mean @ luma), float(rmean @ luma)
    dy = diff @ luma
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(rmean != 0, (mean - rmean) / rmean, np.nan)
        rel_sigma = np.where(rmean != 0, diff.std(axis=0) / math.sqrt(n) / np.abs(rmean), np.nan)
    rmse = float(np.sqrt(np.mean(diff**2)))
    flipped = float(np.sqrt(np.mean((img[::-1] - ref) ** 2)))
    out = {
        "mean_rgb": mean.tolist(),
        "mean_luminance": y,
        "rel_diff_rgb": rel.tolist(),
        "rel_diff_luminance": (y - ry) / ry if ry else float("nan"),
        "rel_diff_sigma_rgb": rel_sigma.tolist(),
        "rel_diff_sigma_luminance": float(dy.std() / math.sqrt(n) / abs(ry)) if ry else float("nan"),
        "rmse": rmse,
        "rel_rmse": rmse / float(rmean.mean()) if rmean.mean() else float("nan"),
    }
    if flipped < 0.7 * rmse:
        out["warning"] = f"RMSE of the vertically flipped image is {flipped:.4g} < {rmse:.4g}: rows upside down?"
    return out


def fnum(v, spec=".3f", width=0):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        s = "-"
    else:
        s = format(v, spec)
    return s.rjust(width) if width else s


def pct(v, sigma=None):
    if v is None or not math.isfinite(v):
        return "-"
    s = f"{100 * v:+.2f}%"
    if sigma is not None and math.isfinite(sigma):
        s += f"±{100 * sigma:.2f}"
    return s


def table(headers: list[str], rows: list[list[str]], left: int = 1) -> str:
    """A plain-text table; the first `left` columns are left-aligned, the others right."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    line = "  ".join(h.ljust(w) if j < left else h.rjust(w) for j, (h, w) in enumerate(zip(headers, widths)))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(c.ljust(w) if j < left else c.rjust(w) for j, (c, w) in enumerate(zip(r, widths)))
            for r in rows]
    return "\n".join([line, sep, *body])


# --------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------


def parse_args(argv):
    p = argparse.ArgumentParser(
        description="Render a scene with pathlog and Mitsuba 3 (scalar_rgb, llvm_ad_rgb) and "
        "compare speed, mean colour per max depth and per-pixel RMSE against a high-spp "
        "Mitsuba reference.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--scene", type=Path, default=DEFAULT_SCENE, help="scene XML (Mitsuba 3 subset)")
    p.add_argument("--spp", type=int, default=None, help="samples per pixel of the timed renders (default 64; --quick 16)")
    p.add_argument("--ref-spp", type=int, default=None, help="samples per pixel of the reference (default 4096; --quick 256)")
    p.add_argument("--width", type=int, default=None, help="image width (default 128; --quick 64)")
    p.add_argument("--height", type=int, default=None, help="image height (default: width)")
    p.add_argument("--depths", default=None, help="comma-separated max depths, Mitsuba's meaning (default 1,2,3,5,-1; --quick 2,-1)")
    p.add_argument("--threads", type=int, default=None, help="threads for every renderer (default: all cores)")
    p.add_argument("--seed", type=int, default=0, help="seed of the timed renders")
    p.add_argument("--repeat", type=int, default=1, help="time each render this many times, keep the fastest")
    p.add_argument("--quick", action="store_true", help="smoke test: 64x64, 16 spp, reference 256 spp, depths 2,-1")
    p.add_argument("--variants", default=",".join(VARIANTS), help="Mitsuba variants to time")
    p.add_argument("--ref-variant", default="auto", help="variant for the reference: auto = llvm_ad_rgb if it works, else scalar_rgb")
    p.add_argument("--ref-dir", type=Path, default=REF_DIR, help="reference cache directory")
    p.add_argument("--no-ref-cache", action="store_true", help="re-render the reference even if cached")
    p.add_argument("--mitsuba-only", action="store_true", help="skip pathlog (tests the Mitsuba side and the report)")
    p.add_argument("--pathlog", type=Path, default=DEFAULT_PATHLOG, help="pathlog binary (built with cargo build --release if missing)")
    p.add_argument("--build", action="store_true", help="run cargo build --release first")
    p.add_argument("--llvm-lib", default=None, help="libLLVM.so for llvm_ad_rgb (sets DRJIT_LIBLLVM_PATH)")
    p.add_argument("-D", "--define", action="append", default=[], metavar="NAME=VALUE",
                   help="scene parameter, passed to both renderers (repeatable)")
    p.add_argument("--json", nargs="?", const="-", default=None, metavar="FILE",
                   help="write the results as JSON to FILE, or to stdout (table then goes to stderr)")
    p.add_argument("--_worker", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a._worker:
        return a
    q = a.quick
    a.spp = a.spp or (16 if q else 64)
    a.ref_spp = a.ref_spp or (256 if q else 4096)
    a.width = a.width or (64 if q else 128)
    a.height = a.height or a.width
    a.depths = [int(d) for d in (a.depths or ("2,-1" if q else "1,2,3,5,-1")).split(",") if d.strip()]
    if any(d < -1 or d == 0 for d in a.depths):
        p.error("--depths: each max depth is -1 or >= 1")
    if a.threads is None:
        a.threads = os.cpu_count() or 1
    defs = []
    for d in a.define:
        if "=" not in d:
            p.error(f"-D {d}: expected NAME=VALUE")
        k, v = d.split("=", 1)
        defs.append((k, v))
    a.define = defs
    a.variants = [v for v in a.variants.split(",") if v]
    return a


def main(argv=None) -> int:
    args = parse_args(argv if argv is not None else sys.argv[1:])
    if args._worker:
        return worker_main(args._worker)
    try:
        report = run(args)
    except Failure as e:
        log(f"error: {e}")
        return 2
    finally:
        work = getattr(args, "work", None)
        if work is not None and not os.environ.get("COMPARE_KEEP"):
            shutil.rmtree(work, ignore_errors=True)
    text = format_report(report)
    if args.json == "-":
        log(text)
        print(json.dumps(report, indent=2))
    else:
        print(text)
        if args.json:
            Path(args.json).write_text(json.dumps(report, indent=2))
            print(f"\nJSON written to {args.json}")
    return 0


def run(args) -> dict:
    import numpy as np

    scene = args.scene.resolve()
    root, files = expand_scene(scene)
    shash = scene_hash(root, files, args.define)
    WORK_DIR.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="run-", dir=WORK_DIR))
    args.work = work  # removed by main() at the end (kept with COMPARE_KEEP=1)
    W, H = args.width, args.height
    notes = []

    def mitsuba_xml(spp: int, depth: int, tag: str) -> str:
        r, n = configure_for_mitsuba(root, W, H, spp, depth)
        for x in n:
            if x not in notes:
                notes.append(x)
        path = work / f"mitsuba-{tag}-d{depth}.xml"
        ET.ElementTree(r).write(path, encoding="utf-8", xml_declaration=True)
        return str(path)

    report = {
        "scene": str(scene),
        "scene_hash": shash,
        "width": W,
        "height": H,
        "spp": args.spp,
        "ref_spp": args.ref_spp,
        "depths": args.depths,
        "threads": args.threads,
        "seed": args.seed,
        "repeat": args.repeat,
        "machine": machine_info(),
        "timing": {
            "pathlog": "render_seconds from `pathlog render --json` (else process wall time)",
            "mitsuba": "mi.render + numpy readback, scene loading excluded; llvm: second identical "
            "call, after a warm-up that traces and JIT-compiles",
        },
        "renderers": {},
        "depth_results": {},
        "notes": notes,
    }

    # ---- reference (cached) ----
    mitsuba_version = None
    try:
        import mitsuba

        mitsuba_version = mitsuba.__version__
    except Exception as e:  # noqa: BLE001
        raise Failure(f"cannot import mitsuba (pip install mitsuba): {e}") from None
    report["mitsuba_version"] = mitsuba_version
    ref_dir = args.ref_dir / f"{scene.stem}-{shash[:16]}"
    ref_dir.mkdir(parents=True, exist_ok=True)
    refs, ref_meta, todo = {}, {}, []
    for d in args.depths:
        key = f"{W}x{H}-spp{args.ref_spp}-d{d}"
        npy, meta = ref_dir / f"{key}.npy", ref_dir / f"{key}.json"
        if npy.exists() and meta.exists() and not args.no_ref_cache:
            refs[d] = np.load(npy).astype(np.float64)
            ref_meta[d] = json.loads(meta.read_text()) | {"cached": True, "path": str(npy)}
        else:
            todo.append((d, key, npy, meta))
    if todo:
        ref_variants = ["llvm_ad_rgb", "scalar_rgb"] if args.ref_variant == "auto" else [args.ref_variant]
        for rv in ref_variants:
            chunk = max(1, min(args.ref_spp, (1 << 22) // (W * H))) if rv.startswith("llvm") else args.ref_spp
            jobs = [
                {"depth": d, "xml": mitsuba_xml(args.ref_spp, d, "ref"), "spp": args.ref_spp,
                 "chunk_spp": chunk, "seed": REF_SEED_BASE + 1000 * i, "npy": str(npy)}
                for i, (d, key, npy, meta) in enumerate(todo)
            ]
            log(f"rendering the reference with {rv}: {W}x{H}, {args.ref_spp} spp, depths "
                f"{[t[0] for t in todo]} -> {ref_dir}")
            res = run_worker(rv, "ref", jobs, args, work)
            if res.get("ok"):
                for (d, key, npy, meta), rec in zip(todo, res["jobs"]):
                    m = {"variant": rv, "mitsuba_version": res.get("mitsuba_version"), "scene": str(scene),
                         "scene_hash": shash, "width": W, "height": H, "spp": args.ref_spp, "max_depth": d,
                         "seed": REF_SEED_BASE, "render_seconds": rec["render_seconds"],
                         "threads": res.get("threads"), "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
                    meta.write_text(json.dumps(m, indent=2))
                    refs[d] = np.load(npy).astype(np.float64)
                    ref_meta[d] = m | {"cached": False, "path": str(npy)}
                break
            log(f"  reference with {rv} failed: {res.get('error')}")
        else:
            raise Failure("could not render the Mitsuba reference with any variant")
    report["reference"] = {str(d): ref_meta[d] for d in args.depths}

    # ---- timed renders ----
    # Interleaved: each repeat is one round of every renderer at every depth (Mitsuba's
    # variants, then pathlog with and without a log per depth), so a change of host load
    # during the run hits all renderers alike instead of whichever one was rendering then;
    # each render keeps its fastest repeat.
    images = {}  # (renderer, depth) -> image
    mitsuba_best = {}  # variant -> best worker result so far
    mitsuba_failed = {}  # variant -> failed worker result
    binary = None
    if not args.mitsuba_only:
        binary = ensure_pathlog(args.pathlog.resolve() if args.pathlog != DEFAULT_PATHLOG else args.pathlog, args.build)
    pathlog_best = {}  # (name, depth) -> best record
    runs = (("pathlog", True), ("pathlog --no-log", False))
    for rep in range(args.repeat):
        round_note = f" (repeat {rep + 1}/{args.repeat})" if args.repeat > 1 else ""
        for v in args.variants:
            if v in mitsuba_failed:
                continue
            jobs = [{"depth": d, "xml": mitsuba_xml(args.spp, d, "bench"), "spp": args.spp, "seed": args.seed,
                     "npy": str(work / f"{v}-d{d}.npy")} for d in args.depths]
            log(f"rendering with Mitsuba {v}: {W}x{H}, {args.spp} spp, depths {args.depths}{round_note}")
            res = run_worker(v, "bench", jobs, args, work)
            if not res.get("ok"):
                mitsuba_failed[v] = res
                continue
            best = mitsuba_best.get(v)
            if best is None:
                mitsuba_best[v] = res
            else:
                for b, r in zip(best["jobs"], res["jobs"]):
                    if r["render_seconds"] < b["render_seconds"]:
                        b.update({k: r[k] for k in ("render_seconds", "samples_per_second")})
        if binary is not None:
            for d in args.depths:
                for name, with_log in runs:
                    log(f"rendering with {name}: {W}x{H}, {args.spp} spp, max depth {d}{round_note}")
                    rec = run_pathlog(binary, scene, d, args, work, with_log)
                    best = pathlog_best.get((name, d))
                    if best is None or rec["render_seconds"] < best["render_seconds"]:
                        pathlog_best[(name, d)] = rec

    for v in args.variants:
        if v in mitsuba_failed:
            res = mitsuba_failed[v]
            msg = f"skipped: {res.get('error')}"
            if res.get("hint"):
                msg += f" — {res['hint']}"
            log(f"  Mitsuba {v} {msg}")
            if res.get("output_tail"):
                log("    " + res["output_tail"].replace("\n", "\n    "))
            report["renderers"][v] = {"skipped": msg}
            continue
        best = mitsuba_best[v]
        report["renderers"][v] = {"kind": "mitsuba", "threads": best.get("threads"),
                                  "mitsuba_version": best.get("mitsuba_version"), "per_depth": {}}
        for rec in best["jobs"]:
            d = rec["depth"]
            images[(v, d)] = np.load(rec["npy"]).astype(np.float64)
            report["renderers"][v]["per_depth"][str(d)] = {
                k: rec[k] for k in ("render_seconds", "samples_per_second", "load_seconds", "first_render_seconds")
                if k in rec}

    if args.mitsuba_only:
        report["renderers"]["pathlog"] = {"skipped": "--mitsuba-only"}
        report["renderers"]["pathlog --no-log"] = {"skipped": "--mitsuba-only"}
    else:
        for name, _ in runs:
            report["renderers"][name] = {"kind": "pathlog", "binary": str(binary), "per_depth": {}}
        for d in args.depths:
            for name, _ in runs:
                best = pathlog_best[(name, d)]
                images[(name, d)] = best.pop("image")
                report["renderers"][name]["per_depth"][str(d)] = {
                    k: best[k] for k in ("render_seconds", "samples_per_second", "process_seconds", "timed",
                                         "log_bytes", "json") if k in best}

    # ---- comparison ----
    for d in args.depths:
        dr = {}
        for (name, dd), img in images.items():
            if dd == d:
                dr[name] = compare(img, refs[d])
        dr["reference"] = {"mean_rgb": refs[d].reshape(-1, 3).mean(axis=0).tolist(),
                           "mean_luminance": float(refs[d].reshape(-1, 3).mean(axis=0) @ np.array(LUMA))}
        report["depth_results"][str(d)] = dr
    report["goals"] = goals(report)
    return report


def _sps(report, name, d):
    r = report["renderers"].get(name, {})
    return r.get("per_depth", {}).get(str(d), {}).get("samples_per_second")


def goals(report) -> dict:
    g = {}
    depths = report["depths"]
    for name in ("pathlog", "pathlog --no-log"):
        if "per_depth" not in report["renderers"].get(name, {}):
            continue
        cands = []
        for d in depths:
            c = report["depth_results"][str(d)][name]
            for x, sg in zip(c["rel_diff_rgb"] + [c["rel_diff_luminance"]],
                             c["rel_diff_sigma_rgb"] + [c["rel_diff_sigma_luminance"]]):
                cands.append((abs(x), d, sg))
        worst = max(cands)
        # The difference includes noise: sigma is its 1-sigma noise (a few sigma is noise).
        g[f"{name}: mean within 1% of Mitsuba at every max depth"] = {
            "met": worst[0] < GOAL_MEAN, "worst_abs_rel_diff": worst[0], "at_depth": worst[1],
            "sigma": worst[2]}
        if "per_depth" in report["renderers"].get("scalar_rgb", {}):
            ratios = {d: _sps(report, name, d) / _sps(report, "scalar_rgb", d) for d in depths}
            g[f"{name}: faster than scalar_rgb"] = {"met": min(ratios.values()) > 1.0,
                                                    "min_ratio": min(ratios.values()),
                                                    "ratios": {str(k): v for k, v in ratios.items()}}
    if "per_depth" in report["renderers"].get("pathlog", {}):
        ov = {d: overhead(report, d) for d in depths}
        g["logging overhead (--no-log vs default) under 10%"] = {
            "met": max(ov.values()) < GOAL_OVERHEAD, "max_overhead": max(ov.values()),
            "overheads": {str(k): v for k, v in ov.items()}}
    return g


def overhead(report, d):
    a = report["renderers"]["pathlog"]["per_depth"][str(d)]["render_seconds"]
    b = report["renderers"]["pathlog --no-log"]["per_depth"][str(d)]["render_seconds"]
    return a / b - 1.0


def machine_info() -> dict:
    cpu = None
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "logical_cpus": os.cpu_count()}


def format_report(r: dict) -> str:
    out = []
    m = r["machine"]
    out.append(f"scene {r['scene']} (hash {r['scene_hash'][:16]})")
    out.append(f"{r['width']}x{r['height']}, {r['spp']} spp, seed {r['seed']}, threads {r['threads']}, "
               f"best of {r['repeat']}; machine: {m['cpu']} ({m['logical_cpus']} logical CPUs); "
               f"mitsuba {r.get('mitsuba_version')}")
    out.append(f"timed: pathlog = {r['timing']['pathlog']}; Mitsuba = {r['timing']['mitsuba']}")
    for n in r["notes"]:
        out.append(f"note: {n}")
    names = list(r["renderers"])
    for name in names:
        if "skipped" in r["renderers"][name]:
            out.append(f"{name}: {r['renderers'][name]['skipped']}")
    active = [n for n in names if "per_depth" in r["renderers"][n]]
    depths = r["depths"]

    # speed
    out.append("")
    out.append("Samples per second (millions)")
    heads = ["max depth", *active]
    has = lambda n: n in active  # noqa: E731
    ratio_cols = []
    for p in ("pathlog", "pathlog --no-log"):
        for mv in ("scalar_rgb", "llvm_ad_rgb"):
            if has(p) and has(mv):
                ratio_cols.append((p, mv))
    heads += [f"{p} / {mv}" for p, mv in ratio_cols]
    if has("pathlog") and has("pathlog --no-log"):
        heads.append("log overhead")
    rows = []
    for d in depths:
        row = [str(d)] + [fnum(_sps(r, n, d) / 1e6, ".3f") for n in active]
        row += [fnum(_sps(r, p, d) / _sps(r, mv, d), ".2f") + "x" for p, mv in ratio_cols]
        if has("pathlog") and has("pathlog --no-log"):
            row.append(pct(overhead(r, d)))
        rows.append(row)
    out.append(table(heads, rows))
    pl = r["renderers"].get("pathlog", {}).get("per_depth")
    if pl:
        fin = {d: (pl.get(str(d), {}).get("json") or {}).get("log_finish_seconds") for d in depths}
        if all(isinstance(v, (int, float)) for v in fin.values()):
            out.append("pathlog: of its render time, finishing the log took (s): " + ", ".join(
                f"d{d} {fin[d]:.3f}" for d in depths))
    llvm = r["renderers"].get("llvm_ad_rgb", {}).get("per_depth")
    if llvm:
        out.append("llvm_ad_rgb first render incl. JIT (s): " + ", ".join(
            f"d{d} {llvm[str(d)].get('first_render_seconds', float('nan')):.2f}" for d in depths))

    # accuracy
    out.append("")
    rs = r["ref_spp"]
    refv = {r["reference"][str(d)].get("variant") for d in depths}
    out.append(f"Against the Mitsuba reference ({'/'.join(sorted(refv))}, {rs} spp, cached in "
               f"{Path(r['reference'][str(depths[0])]['path']).parent}): relative difference of the mean "
               "(±1 sigma of noise), per-pixel RMSE")
    heads = ["max depth", "renderer", "mean R", "mean G", "mean B", "dR", "dG", "dB", "dY", "RMSE", "rel RMSE"]
    rows = []
    for d in depths:
        dr = r["depth_results"][str(d)]
        ref = dr["reference"]["mean_rgb"]
        rows.append([str(d), "reference", *(fnum(x, ".5f") for x in ref), "", "", "", "", "", ""])
        for n in active:
            c = dr[n]
            rows.append(["", n, *(fnum(x, ".5f") for x in c["mean_rgb"]),
                         *(pct(x, s) for x, s in zip(c["rel_diff_rgb"], c["rel_diff_sigma_rgb"])),
                         pct(c["rel_diff_luminance"], c["rel_diff_sigma_luminance"]),
                         fnum(c["rmse"], ".5f"), fnum(c["rel_rmse"], ".4f")])
            if c.get("warning"):
                rows.append(["", f"  ! {c['warning']}", *[""] * 9])
    out.append(table(heads, rows, left=2))

    if r.get("goals"):
        out.append("")
        out.append("Goals")
        for k, v in r["goals"].items():
            detail = ", ".join(f"{a}={fnum(b, '.4g') if isinstance(b, float) else b}"
                               for a, b in v.items() if a not in ("met", "ratios", "overheads"))
            out.append(f"  [{'met' if v['met'] else 'NOT met'}] {k} ({detail})")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
