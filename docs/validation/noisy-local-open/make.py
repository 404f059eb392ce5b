#!/usr/bin/env python3
"""A proxy for the TSPPD library's grubhub set that the project may choose on.

Reads the project's own instances (JSON Lines from `learner generate`, open routes
of the `local` generator) and writes each as a TSPPD `.tsp` file whose travel times
are the Euclidean distances scaled to a 1000 x 1000 square, each ordered leg then
multiplied by exp(N(0, SIGMA^2)) drawn independently, rounded to integers; the
legs to `-0` cost 0 (an open route). The coordinates are given as well, so
`--coords` given and `--coords fitted` both apply.

SIGMA = 0.33 is the spread of log(time / distance) read off the grubhub set
(per instance, after fitting one scale): the one number this set takes from it.

    python3 make.py OUT_DIR SEED IN.jsonl [IN.jsonl ...]
"""
import json
import math
import os
import random
import sys

SIGMA = 0.33
SIDE = 1000.0


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    out_dir, seed, inputs = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    os.makedirs(out_dir, exist_ok=True)
    rng = random.Random(seed)
    for path in inputs:
        with open(path) as f:
            for line in f:
                write(out_dir, json.loads(line), rng)


def write(out_dir: str, inst: dict, rng: random.Random) -> None:
    n = len(inst["pickups"])
    # The library's order: +0, -0, +1, -1, ..., +n, -n.
    pts = [inst["depot"], inst["depot"]]
    for p, d in zip(inst["pickups"], inst["deliveries"]):
        pts += [p, d]
    xy = [(round(x * SIDE), round(y * SIDE)) for x, y in pts]
    dim = len(xy)
    rows = []
    for i in range(dim):
        row = []
        for j in range(dim):
            if i == j or j == 1 or i == 1:
                # -0 is reached for free and left never: its row and column are 0.
                row.append(0)
                continue
            d = math.dist(xy[i], xy[j])
            row.append(round(d * math.exp(rng.gauss(0.0, SIGMA))))
        rows.append(row)
    labels = ["+0", "-0"] + [f"{s}{k}" for k in range(1, n + 1) for s in "+-"]
    name = inst["name"]
    with open(os.path.join(out_dir, name + ".tsp"), "w") as f:
        f.write(f"NAME: {name}\nTYPE: TSP\nCOMMENT: size={n} noisy sigma={SIGMA}\n")
        f.write(f"DIMENSION: {dim}\nEDGE_WEIGHT_TYPE: EXPLICIT\n")
        f.write("EDGE_WEIGHT_FORMAT : FULL_MATRIX\nEDGE_WEIGHT_SECTION\n")
        for row in rows:
            f.write(" ".join(map(str, row)) + "\n")
        f.write("NODE_COORD_SECTION\n")
        for lab, (x, y) in zip(labels, xy):
            f.write(f"{lab} {x} {y}\n")
        f.write("PRECEDENCE_SECTION\n")
        for k in range(n + 1):
            f.write(f"+{k} -{k}\n")
        f.write("EOF\n")


if __name__ == "__main__":
    main()
