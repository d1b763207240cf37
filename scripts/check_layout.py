#!/usr/bin/env python3
"""Reports the layout limits of CODE_STYLE.md for every workspace crate.

- import cycles between the top-level modules of one crate (`crate::a` used in `b` and
  `crate::b` in `a`, directly or around a longer loop);
- functions longer than --max-fn lines outside tests (rustfmt layout: a function ends at
  the first `}` back at its own indentation);
- modules (files) longer than --max-module lines, tests included.

Exit status 1 when anything is over, so it can gate CI; `--report` always exits 0.
Usage: scripts/check_layout.py [--max-fn 120] [--max-module 800] [--report]
"""

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# The 6502's opcode dispatch is a table by nature (one arm per opcode), so it is not counted.
TABLE_FNS = {("emu/src/cpu.rs", "step")}


def crates():
    members = re.findall(r'^\s*"([^"]+)",', (ROOT / "Cargo.toml").read_text(), re.M)
    return [m for m in members if (ROOT / m / "src").is_dir()]


def top_module(src: Path, f: Path):
    rel = f.relative_to(src)
    name = rel.parts[0]
    if name in ("lib.rs", "main.rs"):
        return None
    return name[:-3] if name.endswith(".rs") else name


def module_cycles(crate):
    src = ROOT / crate / "src"
    edges = {}
    for f in src.rglob("*.rs"):
        m = top_module(src, f)
        if m is None:
            continue
        text = without_tests(f.read_text())
        uses = set(re.findall(r"\bcrate::([a-z_][a-z0-9_]*)", text))
        for group in re.findall(r"\bcrate::\{([^}]*)\}", text):
            uses |= set(re.findall(r"\b([a-z_][a-z0-9_]*)\b", group))
        edges.setdefault(m, set()).update(u for u in uses if u != m)
    modules = set(edges)
    edges = {m: {u for u in us if u in modules} for m, us in edges.items()}
    # Tarjan's strongly connected components; any component of two or more is a cycle.
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def without_tests(text):
    """The text with `mod tests { ... }` blocks removed: tests may use any module."""
    lines, out, skip = text.split("\n"), [], None
    for line in lines:
        if skip is not None:
            if line == skip + "}":
                skip = None
            continue
        t = TEST_MOD.match(line)
        if t:
            skip = t.group(1)
            continue
        out.append(line)
    return "\n".join(out)


FN = re.compile(r"^(\s*)(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?fn\s+(\w+)")
TEST_MOD = re.compile(r"^(\s*)mod tests\s*\{")


def long_functions(f: Path, limit):
    lines = f.read_text().split("\n")
    out = []
    i = 0
    while i < len(lines):
        t = TEST_MOD.match(lines[i])
        if t:
            # Skip the test module: its closing brace is the next `}` at its indentation.
            indent = t.group(1)
            j = i + 1
            while j < len(lines) and lines[j] != indent + "}":
                j += 1
            i = j + 1
            continue
        m = FN.match(lines[i])
        if m and not lines[i].rstrip().endswith(";"):
            indent = m.group(1)
            j = i
            while j < len(lines) and lines[j] != indent + "}":
                j += 1
            n = j - i + 1
            if n > limit:
                out.append((m.group(7), i + 1, n))
        i += 1
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-fn", type=int, default=120)
    ap.add_argument("--max-module", type=int, default=800)
    ap.add_argument("--report", action="store_true", help="list findings, always exit 0")
    a = ap.parse_args()
    bad = 0
    for crate in crates():
        for cycle in module_cycles(crate):
            print(f"cycle  {crate}: {' <-> '.join(cycle)}")
            bad += 1
        for f in sorted((ROOT / crate / "src").rglob("*.rs")):
            rel = str(f.relative_to(ROOT))
            n = len(f.read_text().split("\n")) - 1
            if n > a.max_module:
                print(f"module {rel}: {n} lines (limit {a.max_module})")
                bad += 1
            for name, line, length in long_functions(f, a.max_fn):
                if (rel, name) in TABLE_FNS:
                    continue
                print(f"fn     {rel}:{line} {name}: {length} lines (limit {a.max_fn})")
                bad += 1
    print(f"check_layout: {bad} over the limits")
    return 0 if a.report or bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
