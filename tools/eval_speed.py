#!/usr/bin/env python3
"""Evaluating from a log (with and without its path-space index) against re-rendering.

Renders a scene with `pathlog render --json` (timed by the renderer itself), builds the
log's index with `pathlog index`, then evaluates each expression with `pathlog eval --json`
four ways -- from the log alone (`--index off`) and from the index (`--index require`)
with eval's default EXR compression (rle), and from the index writing an uncompressed and a
PIZ EXR -- and reports the times and the ratio
re-render time / eval time. An expression is given as a preset name or `expr:TEXT`.

    python3 tools/eval_speed.py --width 1920 --height 1080 --spp 16
    python3 tools/eval_speed.py --log frame.plog --render-json frame.json   # reuse a render
    python3 tools/eval_speed.py --json results.json
    python3 tools/eval_speed.py --log frame.plog --render-json frame.json --batch 4   # + batch

With --batch N it also runs one `pathlog eval` over N frames (links to the same log and its
index) with 32 expressions and with 1, and reports per frame the eval and EXR-write seconds
of the first frame (fresh images) and of the later ones (images reused from the frame before).

The render's own `render_seconds` is what re-rendering costs (the same frame, same spp);
eval times are whole processes as a user runs them (open, match, pass, write). Each eval is
run --repeat times and the fastest is kept (the machine may be shared).
"""

import argparse
import json
import os
import subprocess
import sys
import time

DEFAULT_EXPRS = ["gi", "direct_diffuse", "reflection", "rgb", "expr:C<RD>{3}L"]

# 32 expressions for --batch: Cornell-box labels, bounces, lobes, ends and boolean forms.
BATCH_EXPRS = [
    "C<RD>L", "C<RD>.+L", "C.*L", "C<RS>.*L", "C<RG>.*L", "C<TS>.*L", "C<RD><RD>L",
    "C<RD>{3}L", "C<RD>{2,}L", "CL", "C.*B", "C.*O", "C<RD>'floor'.*L", "C<RD>'back'.*L",
    "C<RD>'left'.*L", "C<RD>'right'.*L", "C<RD>'tall_box'.*L", "C<R[GS]>.+L",
    "C<RD>.*<RD>L", "C.*<RS>.*L", "C<RD>[^'floor'].*L", "C<RD>.*'floor'.*L", "C<RD>{4,}L",
    "C.{1,2}L", "C.{3}L", "C.{4,}L", "C<RD>L|C<RD><RD>L", "C.*L-(C<RD>L)",
    "C<RD>.*L&C.*<RD>L", "C<.D>.*L", "C<RD>'ceiling'.*L", "C<RD>{5,}L",
]


def batch(pathlog, log, frames, exprs, out_dir):
    """One `pathlog eval` over `frames` links to `log` with `exprs`: per-frame figures."""
    d = os.path.join(out_dir, f"batch{len(exprs)}")
    os.makedirs(d, exist_ok=True)
    lpes = os.path.join(d, "lpes.toml")
    with open(lpes, "w") as f:
        for i, e in enumerate(exprs):
            f.write(f'[[lpe]]\nname = "e{i}"\nexpr = "{e}"\n')
    logs = []
    for i in range(frames):
        link = os.path.join(d, f"f{i}.plog")
        for src, dst in [(log, link), (log + ".pidx", link + ".pidx")]:
            if os.path.lexists(dst):
                os.remove(dst)
            os.symlink(os.path.abspath(src), dst)
        logs.append(link)
    t = time.perf_counter()
    out = json.loads(run([pathlog, "eval", *logs, "--lpe-file", lpes,
                          "--out-dir", os.path.join(d, "exr"), "--json"]))
    wall = time.perf_counter() - t
    per = [(x["eval_seconds"], x["write_seconds"], x["seconds"]) for x in out["logs"]]
    later = per[1:] or per
    mean = lambda k: sum(x[k] for x in later) / len(later)
    return {"expressions": len(exprs), "frames": frames, "wall": wall,
            "first_eval_s": per[0][0], "first_write_s": per[0][1], "first_s": per[0][2],
            "later_eval_s": mean(0), "later_write_s": mean(1), "later_s": mean(2)}


def run(cmd):
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"failed ({out.returncode}): {' '.join(cmd)}\n{out.stderr}")
    return out.stdout


def eval_once(pathlog, log, expr, mode, compression, out):
    sel = ["--lpe", expr[5:]] if expr.startswith("expr:") else ["--preset", expr]
    comp = [] if compression is None else ["--compression", compression]
    t = time.perf_counter()
    stdout = run([pathlog, "eval", log, *sel, "--out", out, *comp, "--index", mode, "--json"])
    wall = time.perf_counter() - t
    d = json.loads(stdout)["logs"][0]
    d["wall"] = wall
    return d


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pathlog", default="target/release/pathlog")
    ap.add_argument("--scene", default="fixtures/cbox.xml")
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--out-dir", default="target/eval-speed")
    ap.add_argument("--log", help="use this log instead of rendering (with --render-json)")
    ap.add_argument("--render-json", help="the `pathlog render --json` line of --log")
    ap.add_argument("--depth", type=int, default=None, help="index depth (default: pathlog's)")
    ap.add_argument("--expr", action="append", help="preset name or expr:TEXT (repeatable)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--batch", type=int, default=0, metavar="N",
                    help="also time a batch of N frames with 32 expressions and with 1")
    ap.add_argument("--json", nargs="?", const="-", help="also write JSON (to FILE or stdout)")
    a = ap.parse_args()
    exprs = a.expr or DEFAULT_EXPRS
    os.makedirs(a.out_dir, exist_ok=True)

    if a.log:
        log = a.log
        if not a.render_json:
            sys.exit("--log needs --render-json (the render's timing)")
        with open(a.render_json) as f:
            render = json.loads(f.read().strip().splitlines()[-1])
    else:
        log = os.path.join(a.out_dir, "frame.plog")
        render = json.loads(run([a.pathlog, "render", a.scene, "--width", str(a.width),
                                 "--height", str(a.height), "--spp", str(a.spp),
                                 "--out", log, "--json"]).strip().splitlines()[-1])
    render_s = render["render_seconds"]

    cmd = [a.pathlog, "index", log, "--json"]
    if a.depth is not None:
        cmd += ["--depth", str(a.depth)]
    t = time.perf_counter()
    ix = json.loads(run(cmd))["logs"][0]
    index_s = time.perf_counter() - t

    exr = os.path.join(a.out_dir, "eval.exr")
    rows = []
    for e in exprs:
        best = {}
        # None: eval's default EXR compression (rle).
        for label, mode, comp in [("log", "off", None), ("index", "require", None),
                                  ("index_none", "require", "none"),
                                  ("index_piz", "require", "piz")]:
            runs = [eval_once(a.pathlog, log, e, mode, comp, exr) for _ in range(a.repeat)]
            best[label] = min(runs, key=lambda d: d["wall"])
        u = best["index"]["index"]
        rows.append({
            "expr": e,
            "log_s": best["log"]["wall"],
            "index_s": best["index"]["wall"],
            "index_none_s": best["index_none"]["wall"],
            "index_piz_s": best["index_piz"]["wall"],
            "index_eval_s": best["index_none"]["eval_seconds"],
            "index_open_s": best["index_none"]["open_seconds"],
            "write_none_s": best["index_none"]["write_seconds"],
            "pixels_from_log": u["pixels_from_log"],
            "pixels": u["pixels_from_log"] + u["pixels_from_index"],
        })

    batches = []
    if a.batch > 0:
        for exprs_b in (BATCH_EXPRS, BATCH_EXPRS[1:2]):
            batches.append(batch(a.pathlog, log, a.batch, exprs_b, a.out_dir))

    info = {
        "batches": batches,
        "scene": render.get("scene"), "width": render["width"], "height": render["height"],
        "spp": render["spp"], "render_seconds": render_s,
        "log_bytes": ix["log_bytes"], "entries": ix["entries"],
        "index_bytes": ix["index_bytes"], "index_depth": ix["depth"],
        "index_records_per_pixel": ix["records_per_pixel"], "index_seconds": index_s,
        "rows": rows,
    }
    p = lambda *x: print(*x, file=sys.stderr if a.json == "-" else sys.stdout)
    p(f"{info['width']}x{info['height']}, {info['spp']} spp: render {render_s:.1f} s; "
      f"log {ix['log_bytes']/1e6:.0f} MB ({ix['entries']} entries); index depth {ix['depth']} "
      f"{ix['index_bytes']/1e6:.1f} MB ({ix['records_per_pixel']:.2f} records/pixel), "
      f"built in {index_s:.2f} s")
    p("| expression | from the log | from the index | index, EXR uncompressed | index, EXR piz "
      "| of which open / eval / write (uncompressed) | pixels from the log | re-render / index |")
    p("|---|---|---|---|---|---|---|---|")
    for r in rows:
        p(f"| `{r['expr']}` | {r['log_s']:.3f} s | {r['index_s']:.3f} s | {r['index_none_s']:.3f} s "
          f"| {r['index_piz_s']:.3f} s "
          f"| {r['index_open_s']:.3f} / {r['index_eval_s']:.3f} / {r['write_none_s']:.3f} s "
          f"| {100*r['pixels_from_log']/max(r['pixels'],1):.1f} % "
          f"| {render_s/r['index_s']:.0f}× ({render_s/r['index_none_s']:.0f}× uncompressed, "
          f"{render_s/r['index_piz_s']:.0f}× piz) |")
    if batches:
        p("| batch | frames | whole process | first frame: eval / write | later frames: eval / "
          "write (mean) |")
        p("|---|---|---|---|---|")
        for b in batches:
            p(f"| {b['expressions']} expressions | {b['frames']} | {b['wall']:.2f} s "
              f"| {b['first_eval_s']:.3f} / {b['first_write_s']:.3f} s "
              f"| {b['later_eval_s']:.3f} / {b['later_write_s']:.3f} s |")
    if a.json:
        s = json.dumps(info, indent=2)
        if a.json == "-":
            print(s)
        else:
            with open(a.json, "w") as f:
                f.write(s)


if __name__ == "__main__":
    main()
