#!/usr/bin/env python3
"""Runs the same `warpzone` benchmarks with two binaries, alternating A B A B, and prints
every numeric figure of their JSON side by side (median of the rounds, and B/A).

Use it to show a change kept its speed, e.g. a refactor against the commit before it:

    git worktree add /tmp/old <commit> && (cd /tmp/old && cargo build --release -p warpzone)
    scripts/bench/ab.py /tmp/old/target/release/warpzone target/release/warpzone --rounds 2

Alternating the binaries spreads slow drift of the machine (heat, other load) over both.
"""

import argparse
import json
import statistics
import subprocess
import sys

BENCHES = {
    "env": ["env", "bench", "--json", "--seconds", "5"],
    "actor": ["bench", "actor", "--json", "--seconds", "10"],
    "replay": ["bench", "replay", "--json", "--seconds", "10"],
    "learner": ["bench", "learner", "--json", "--seconds", "10", "--threads", "2"],
}


def leaves(obj, prefix=""):
    """Numeric leaves of a JSON value as {"a.b.c": number}."""
    out = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(leaves(v, f"{prefix}{k}."))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.update(leaves(v, f"{prefix}{i}."))
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        out[prefix[:-1]] = float(obj)
    return out


def run(binary, args):
    p = subprocess.run([binary, *args], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"ab: {binary} {' '.join(args)} failed ({p.returncode}): {p.stderr.strip()[-400:]}")
    lines = [line for line in p.stdout.splitlines() if line.startswith("{")]
    if not lines:
        sys.exit(f"ab: {binary} {' '.join(args)} printed no JSON line")
    return leaves(json.loads(lines[-1]))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", help="baseline warpzone binary")
    ap.add_argument("b", help="candidate warpzone binary")
    ap.add_argument("--rounds", type=int, default=2, help="A B pairs per benchmark (default 2)")
    ap.add_argument("--only", default=",".join(BENCHES), help="comma-separated: " + ",".join(BENCHES))
    ap.add_argument("--json", action="store_true", help="print the medians as one JSON object last")
    opts = ap.parse_args()
    if opts.rounds < 1:
        sys.exit("ab: --rounds must be at least 1")
    result = {}
    for name in opts.only.split(","):
        if name not in BENCHES:
            sys.exit(f"ab: unknown benchmark {name!r}; choose from {', '.join(BENCHES)}")
        runs = {"a": [], "b": []}
        for r in range(opts.rounds):
            for side, binary in (("a", opts.a), ("b", opts.b)):
                print(f"ab: {name} round {r + 1}/{opts.rounds} {side} ...", file=sys.stderr, flush=True)
                runs[side].append(run(binary, BENCHES[name]))
        keys = [k for k in runs["a"][0] if all(k in x for x in runs["a"] + runs["b"])]
        print(f"\n{name}: median of {opts.rounds} rounds")
        print(f"  {'figure':<48} {'A':>14} {'B':>14} {'B/A':>7}")
        result[name] = {}
        for k in keys:
            a = statistics.median(x[k] for x in runs["a"])
            b = statistics.median(x[k] for x in runs["b"])
            ratio = b / a if a else float("nan")
            result[name][k] = {"a": a, "b": b, "ratio": ratio}
            print(f"  {k:<48} {a:>14.4g} {b:>14.4g} {ratio:>7.3f}")
    if opts.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
