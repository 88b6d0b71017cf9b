#!/usr/bin/env python3
"""Compare two outputs of the same command on two machines (x86-64 and aarch64).

    compare_numbers.py json A.json B.json [REL [ABS]]   JSON documents: same structure,
                                                        same strings, numbers within REL
                                                        relative or ABS absolute
    compare_numbers.py text A.txt B.txt [REL [ABS]]     text: same words, numbers likewise

REL defaults to 1e-9, ABS to 0 (relative only). ABS is for values that are zero up to
rounding (a coordinate of a few micrometres, whose last bits are a large share of it).
Prints the largest relative difference and the largest absolute one among the values past
REL; exits 1 on a mismatch.
"""
import json
import math
import re
import sys

NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def rel(a, b):
    if a == b:
        return 0.0
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return 0.0
    scale = max(abs(a), abs(b))
    return abs(a - b) / scale if scale > 0 else 0.0


def walk(a, b, path, out):
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None or isinstance(a, str):
        if a != b:
            out.append((math.inf, path, a, b))
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)):
        out.append((rel(float(a), float(b)), path, a, b))
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            walk(x, y, f"{path}[{i}]", out)
    elif isinstance(a, dict) and isinstance(b, dict) and a.keys() == b.keys():
        for k in a:
            walk(a[k], b[k], f"{path}.{k}", out)
    else:
        out.append((math.inf, path, type(a).__name__, type(b).__name__))


def text_items(t):
    items = []
    for line_no, line in enumerate(t.splitlines(), 1):
        pos = 0
        for m in NUMBER.finditer(line):
            words = line[pos:m.start()].split()
            items.extend((f"line {line_no}", w) for w in words)
            items.append((f"line {line_no}", float(m.group())))
            pos = m.end()
        items.extend((f"line {line_no}", w) for w in line[pos:].split())
    return items


def main():
    kind, fa, fb = sys.argv[1:4]
    limit = float(sys.argv[4]) if len(sys.argv) > 4 else 1e-9
    floor = float(sys.argv[5]) if len(sys.argv) > 5 else 0.0
    ta, tb = open(fa).read(), open(fb).read()
    out = []
    if kind == "json":
        walk(json.loads(ta), json.loads(tb), "$", out)
    else:
        ia, ib = text_items(ta), text_items(tb)
        if len(ia) != len(ib):
            out.append((math.inf, "item count", len(ia), len(ib)))
        for (pa, a), (_, b) in zip(ia, ib):
            walk(a, b, pa, out)
    numbers = sum(1 for o in out if o[0] < math.inf)
    worst = max(out, default=(0.0, "-", None, None))
    print(f"{fa} vs {fb}: {len(out)} values ({numbers} numeric), largest relative difference "
          f"{worst[0]:.3g} at {worst[1]} ({worst[2]} vs {worst[3]})")
    past = [o for o in out if o[0] > limit]
    bad = [o for o in past if not (isinstance(o[2], (int, float)) and isinstance(o[3], (int, float))
                                   and abs(o[2] - o[3]) <= floor)]
    if past:
        worst_abs = max((abs(o[2] - o[3]) for o in past
                         if isinstance(o[2], (int, float)) and isinstance(o[3], (int, float))),
                        default=math.inf)
        print(f"  {len(past)} values past {limit:g} relative, largest absolute difference among "
              f"them {worst_abs:.3g} (limit {floor:g})")
    for o in bad[:10]:
        print(f"  MISMATCH {o[1]}: {o[2]} vs {o[3]} (relative {o[0]:.3g})")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
