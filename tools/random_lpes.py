#!/usr/bin/env python3
"""Writes a random --lpe-file TOML (labels of fixtures/glossy.xml, counts, sets, .*, boolean ops):
`python3 tools/random_lpes.py N [SEED] > F.toml`. A compile-time benchmark input: before the
grouping planner, 140 such expressions took 12 s to compile; see tools/README.md."""
import random, sys
n = int(sys.argv[1]); seed = int(sys.argv[2]) if len(sys.argv) > 2 else 1
rng = random.Random(seed)
OBJ = ["floor","ceiling","back","green-wall","red-wall","mirror-ball","gold-ball","crystal","plastic-box","plastic-ball"]
MAT = ["white","green","red","mirror","rough-gold","glass","blue-plastic","orange-plastic"]
LIGHTS = ["lamp-glow","bulb"]
def event():
    r = rng.random()
    if r < 0.25: return rng.choice(["R","T","D","G","S","."])
    if r < 0.55:
        t = rng.choice(["R","T","."]); s = rng.choice(["D","G","S","."])
        lab = rng.choice(["'%s'" % rng.choice(OBJ), "'m%s'" % rng.choice(MAT), ""])
        return "<%s%s%s>" % (t, s, lab)
    if r < 0.75:
        k = rng.randint(2, 3)
        return "[%s]" % " ".join(rng.sample(["R","T","<RD>","<RG>","<TS>","<..'%s'>" % rng.choice(OBJ), "<RG'%s'>" % rng.choice(OBJ)], k))
    return "'%s'" % rng.choice(OBJ)
def item():
    r = rng.random()
    if r < 0.25: return ".*"
    e = event()
    r = rng.random()
    if r < 0.2: return e + "{%d}" % rng.randint(1, 4)
    if r < 0.3: return e + "*"
    if r < 0.4: return e + "+"
    if r < 0.45: return e + "?"
    return e
def path():
    items = [item() for _ in range(rng.randint(1, 4))]
    if items[0].startswith("'"): items[0] = "." + items[0]
    body = "".join(items)
    term = rng.choice(["L", "<L'%s'>" % rng.choice(LIGHTS), "[LO]", "B", "[LB]"])
    return "C" + body + term
def expr():
    r = rng.random()
    if r < 0.5: return path()
    op = rng.choice(["-", "&", "|", "^", "&^"])
    if op == "^": return "^(%s)" % path()
    return "(%s)%s(%s)" % (path(), op, path())
for i in range(n):
    print("[[lpe]]\nname = \"e%d\"\nexpr = \"%s\"\n" % (i, expr().replace('"', '\\"')))
