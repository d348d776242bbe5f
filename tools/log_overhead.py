#!/usr/bin/env python3
"""Logging overhead of `pathlog render`: the same render with and without a log, interleaved.

On a shared machine a render's wall time swings by tens of per cent between identical runs,
and renders timed one after the other see different host loads (what
`tools/compare_mitsuba.py` does). This script alternates the variants round by round so each
round's renders see about the same load, and reports per variant the fastest and median wall
time (`render_seconds` of `render --json`, the log's finish included), CPU time (user + sys
of the process), `log_finish_seconds`, and against `--no-log`: fastest/fastest and the
median of the per-round ratios (with a 90 % bootstrap interval); with several builds that
log, each later one is also compared round by round with the first.

Variants are `NAME=BINARY` (with a log) or `NAME=BINARY:nolog`; by default the binary under
test with and without a log. Comparing two builds in one run (e.g. before and after a
change):

    python3 tools/log_overhead.py --rounds 16 \\
        nolog=target/release/pathlog:nolog old=/tmp/pathlog-old new=target/release/pathlog

`--cachegrind` runs each variant once under `valgrind --tool=cachegrind` instead (one
thread unless --threads is given): instruction and cache-miss counts do not depend on the
machine's load, so a change's effect on the work done can be seen even when wall times are
noise.
"""

import argparse
import json
import os
import random
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def parse_variant(text, default_binary):
    name, _, rest = text.partition("=")
    if not name:
        raise SystemExit(f"bad variant {text!r}: expected NAME=BINARY[:nolog]")
    binary, _, mode = (rest or default_binary).partition(":")
    if mode not in ("", "nolog"):
        raise SystemExit(f"bad variant {text!r}: the suffix may only be ':nolog'")
    binary = binary or default_binary
    if not Path(binary).is_file():
        raise SystemExit(f"variant {name}: no binary at {binary}")
    return {"name": name, "binary": binary, "log": mode != "nolog"}


def render_args(args, variant, out_dir):
    cmd = [
        variant["binary"], "render", str(args.scene),
        "--width", str(args.width), "--height", str(args.height or args.width),
        "--spp", str(args.spp), "--max-depth", str(args.max_depth),
        "--threads", str(args.threads), "--seed", "0", "--json",
    ]
    if variant["log"]:
        cmd += ["--out", str(out_dir / f"{variant['name']}.plog"), "--no-index"]
    else:
        cmd += ["--no-log"]
    return cmd


def run_timed(cmd):
    # /usr/bin/time is not everywhere; os.wait4 gives the child's CPU time directly.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed with exit code {proc.returncode}")
    info = json.loads(out.decode().strip().splitlines()[-1])
    return {
        "wall": float(info["render_seconds"]),
        "finish": float(info.get("log_finish_seconds", 0.0)),
        # The finish by phase (binaries from 2026-12-14 on; older ones print none).
        "phases": (info.get("log") or {}).get("finish_phases"),
        "cpu": usage.ru_utime + usage.ru_stime,
    }


def paired(xs, ys, key):
    """The median of the per-round ratios x/y − 1 and a 90 % bootstrap interval for it
    (2000 resamples of the rounds, fixed seed: the same runs give the same interval)."""
    ratios = [x[key] / y[key] for x, y in zip(xs, ys)]
    rng = random.Random(0)
    medians = sorted(statistics.median(rng.choices(ratios, k=len(ratios)))
                     for _ in range(2000))
    return (statistics.median(ratios) - 1, medians[int(0.05 * len(medians))] - 1,
            medians[int(0.95 * len(medians)) - 1] - 1)


def timed(args, variants, out_dir):
    runs = {v["name"]: [] for v in variants}
    for r in range(args.rounds):
        for v in variants:
            # The previous round's log is removed untimed: renaming a new log over an old
            # one frees the old file's blocks inside the rename, which on a filesystem with
            # online discard (ext4 `-o discard` here) costs ~15 ms for 17 MB — a cost of
            # replacing a file, not of logging, that no `--no-log` render pays.
            (out_dir / f"{v['name']}.plog").unlink(missing_ok=True)
            runs[v["name"]].append(run_timed(render_args(args, v, out_dir)))
        print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)
    base = next((v["name"] for v in variants if not v["log"]), None)
    report = {}
    for v in variants:
        rs = runs[v["name"]]
        rec = {
            "log": v["log"],
            "binary": v["binary"],
            "wall_min": min(x["wall"] for x in rs),
            "wall_median": statistics.median(x["wall"] for x in rs),
            "cpu_min": min(x["cpu"] for x in rs),
            "cpu_median": statistics.median(x["cpu"] for x in rs),
            "finish_median": statistics.median(x["finish"] for x in rs),
            "runs": rs,
        }
        if all(x["phases"] for x in rs):
            rec["finish_phases_median"] = {
                k: statistics.median(x["phases"][k] for x in rs) for k in rs[0]["phases"]}
        if base and v["name"] != base:
            b = runs[base]
            rec["overhead_wall_min"] = rec["wall_min"] / min(x["wall"] for x in b) - 1
            rec["overhead_cpu_min"] = rec["cpu_min"] / min(x["cpu"] for x in b) - 1
            # (median, 90 % interval low, high) of the per-round ratios.
            rec["overhead_wall_paired"] = paired(rs, b, "wall")
            rec["overhead_cpu_paired"] = paired(rs, b, "cpu")
            rec["overhead_wall_paired_median"] = rec["overhead_wall_paired"][0]
            rec["overhead_cpu_paired_median"] = rec["overhead_cpu_paired"][0]
        report[v["name"]] = rec
    # Two builds with a log: each later one against the first, round by round (more
    # precise than comparing their overheads, each of which carries the no-log runs' noise).
    logged = [v["name"] for v in variants if v["log"]]
    for name in logged[1:]:
        first = runs[logged[0]]
        report[name]["against"] = logged[0]
        report[name]["against_wall_paired"] = paired(runs[name], first, "wall")
        report[name]["against_cpu_paired"] = paired(runs[name], first, "cpu")
    print(f"{args.width}x{args.height or args.width}, {args.spp} spp, max depth "
          f"{args.max_depth}, {args.threads} threads, {args.rounds} interleaved rounds; "
          f"against {base or '(no --no-log variant)'}")
    print(f"{'variant':10s} {'wall min':>9s} {'median':>8s} {'cpu min':>8s} {'median':>8s} "
          f"{'finish':>8s}   overhead: wall min  paired   cpu min  paired")
    for name, rec in report.items():
        line = (f"{name:10s} {rec['wall_min']:9.3f} {rec['wall_median']:8.3f} "
                f"{rec['cpu_min']:8.2f} {rec['cpu_median']:8.2f} "
                f"{rec['finish_median'] * 1e3:6.1f}ms")
        if "overhead_wall_min" in rec:
            line += (f"   {rec['overhead_wall_min']:+9.1%} {rec['overhead_wall_paired_median']:+7.1%}"
                     f"  {rec['overhead_cpu_min']:+8.1%} {rec['overhead_cpu_paired_median']:+7.1%}")
        print(line)
    for name, rec in report.items():
        if "finish_phases_median" in rec:
            print(f"  {name}: finish by phase (medians) "
                  + ", ".join(f"{k} {v * 1e3:.1f} ms"
                              for k, v in rec["finish_phases_median"].items()))
    print("paired medians with 90 % bootstrap intervals:")

    def show(name, other, wall, cpu):
        print(f"  {name:10s} against {other}: "
              + ", ".join(f"{what} {m:+.1%} [{lo:+.1%}, {hi:+.1%}]"
                          for what, (m, lo, hi) in (("wall", wall), ("cpu", cpu))))

    for name, rec in report.items():
        if "overhead_wall_paired" in rec:
            show(name, base, rec["overhead_wall_paired"], rec["overhead_cpu_paired"])
        if "against" in rec:
            show(name, rec["against"], rec["against_wall_paired"], rec["against_cpu_paired"])
    return report


def cachegrind(args, variants, out_dir):
    report = {}
    for v in variants:
        cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=yes", "--LL=2097152,16,64",
               f"--cachegrind-out-file={out_dir / (v['name'] + '.cg')}"]
        cmd += render_args(args, v, out_dir)
        print(f"cachegrind: {v['name']} ...", file=sys.stderr)
        p = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if p.returncode != 0:
            raise SystemExit(f"valgrind failed for {v['name']}:\n{p.stderr[-2000:]}")
        counts = {}
        for key, pat in (("instructions", r"I\s+refs:\s+([\d,]+)"),
                         ("d1_misses", r"D1\s+misses:\s+([\d,]+)"),
                         ("ll_misses", r"LL misses:\s+([\d,]+)")):
            m = re.search(pat, p.stderr)
            counts[key] = int(m.group(1).replace(",", "")) if m else None
        report[v["name"]] = counts
    base = next((v["name"] for v in variants if not v["log"]), None)
    print(f"cachegrind, {args.width}x{args.height or args.width}, {args.spp} spp, max depth "
          f"{args.max_depth}, {args.threads} thread(s)")
    print(f"{'variant':10s} {'instructions':>15s} {'vs no log':>10s} {'D1 misses':>12s} "
          f"{'LL misses':>12s}")
    for name, c in report.items():
        rel = ""
        if base and name != base and c["instructions"] and report[base]["instructions"]:
            rel = f"{c['instructions'] / report[base]['instructions'] - 1:+.2%}"
        print(f"{name:10s} {c['instructions']:15,d} {rel:>10s} {c['d1_misses']:12,d} "
              f"{c['ll_misses']:12,d}")
    return report


def main():
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n", 2)[2],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("variants", nargs="*",
                    help="NAME=BINARY or NAME=BINARY:nolog (default: the binary with and "
                         "without a log)")
    ap.add_argument("--pathlog", default=str(ROOT / "target/release/pathlog"),
                    help="the binary of the default variants (default: %(default)s)")
    ap.add_argument("--scene", default=str(ROOT / "fixtures/cbox.xml"))
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=None, help="default: the width")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--max-depth", type=int, default=-1)
    ap.add_argument("--threads", type=int, default=None,
                    help="default: all cores; 1 with --cachegrind")
    ap.add_argument("--rounds", type=int, default=10,
                    help="interleaved rounds (default: %(default)s)")
    ap.add_argument("--cachegrind", action="store_true",
                    help="count instructions and cache misses instead of timing "
                         "(default size 64x64)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args()
    if args.threads is None:
        args.threads = 1 if args.cachegrind else (os.cpu_count() or 1)
    if args.cachegrind and args.width == 128 and args.height is None:
        args.width = 64
    variants = [parse_variant(v, args.pathlog) for v in args.variants] or [
        parse_variant(f"nolog={args.pathlog}:nolog", args.pathlog),
        parse_variant(f"log={args.pathlog}", args.pathlog),
    ]
    if len({v["name"] for v in variants}) != len(variants):
        raise SystemExit("variant names must differ")
    with tempfile.TemporaryDirectory(prefix="pathlog-overhead-") as tmp:
        out_dir = Path(tmp)
        report = cachegrind(args, variants, out_dir) if args.cachegrind else timed(
            args, variants, out_dir)
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"settings": {k: v for k, v in vars(args).items() if k != "variants"},
             "results": report}, indent=2))


if __name__ == "__main__":
    main()
