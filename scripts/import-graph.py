#!/usr/bin/env python3
"""Checks the module layering of the crate (docs/ARCHITECTURE.md, "Layers").

Reads every `src/**/*.rs`, collects the `crate::<module>` paths each file names
(in `use` items and in expressions), and builds two graphs:

* top-level modules (`src/<m>.rs` or `src/<m>/`), where every `cli.rs` file — the
  top-level one and the per-module `<m>/cli.rs` front ends — counts as the node
  `cli`, and `server.rs` as part of the front end `api`;
* the files of `src/api/` and of `src/service/` (one node per file or sub-folder).

It fails (exit 1) when either graph has a cycle, when a module below the front
ends imports `api` or `cli`, or when a module other than `service`, `api`, `cli`
imports `service`. Prints the graph with --print. Comment lines are ignored;
paths inside string literals are rare enough here not to matter.
"""
import re
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "src"
PATH_RE = re.compile(r"\bcrate::([a-z_][a-z0-9_]*)(?:::([a-z_][a-z0-9_]*))?")
USE_GROUP_RE = re.compile(r"\buse\s+crate::\{([^;]*)\}", re.S)
SUPER_RE = re.compile(r"\bsuper::([a-z_][a-z0-9_]*)")
FRONT = {"api", "cli"}


def top_node(rel: Path) -> str | None:
    parts = rel.parts
    if parts[-1] == "cli.rs":
        return "cli"
    if len(parts) == 1:
        stem = rel.stem
        if stem in ("lib", "main"):
            return None
        return "api" if stem == "server" else stem
    return parts[0]


def code_of(path: Path) -> str:
    lines = []
    for line in path.read_text().splitlines():
        s = line.strip()
        if s.startswith("//"):
            continue
        lines.append(line)
    return "\n".join(lines)


def targets(text: str):
    """(module, submodule or None) pairs named with `crate::`."""
    out = set(PATH_RE.findall(text))
    for group in USE_GROUP_RE.findall(text):
        for item in re.split(r"[,{}\s]+", group):
            m = re.match(r"([a-z_][a-z0-9_]*)(?:::([a-z_][a-z0-9_]*))?", item)
            if m:
                out.add((m.group(1), m.group(2) or ""))
    return out


def sccs(graph):
    index, low, stack, on, res, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
                res.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in list(graph):
        if v not in index:
            visit(v)
    return res


def main() -> int:
    top = defaultdict(set)
    sub = {"api": defaultdict(set), "service": defaultdict(set)}
    where = defaultdict(list)
    modules = {p.stem if p.is_file() else p.name for p in ROOT.iterdir()}
    for path in sorted(ROOT.rglob("*.rs")):
        rel = path.relative_to(ROOT)
        node = top_node(rel)
        if node is None:
            continue
        text = code_of(path)
        top.setdefault(node, set())
        for m, s in targets(text):
            if m not in modules:
                continue
            tgt = "api" if m == "server" else m
            if s == "cli":
                tgt = "cli"
            if tgt != node:
                top[node].add(tgt)
                where[(node, tgt)].append(str(rel))
        # file-level graphs inside api/ and service/
        if len(rel.parts) >= 2 and rel.parts[0] in sub and rel.name != "cli.rs":
            pkg = rel.parts[0]
            me = rel.parts[1].removesuffix(".rs")
            if me == "mod":
                me = "(mod)"
            g = sub[pkg]
            g.setdefault(me, set())
            names = set()
            for m, s in targets(text):
                if m == pkg and s:
                    names.add(s)
            if len(rel.parts) == 2:
                names |= set(SUPER_RE.findall(text))
            for n in names:
                if (ROOT / pkg / f"{n}.rs").exists() or (ROOT / pkg / n).is_dir():
                    if n != me:
                        g[me].add(n)
    problems = []
    for comp in sccs(top):
        problems.append("cycle between modules: " + " <-> ".join(comp))
    for pkg, g in sub.items():
        for comp in sccs(g):
            problems.append(f"cycle between files of {pkg}/: " + " <-> ".join(comp))
    for node, outs in top.items():
        for t in outs:
            if t in FRONT and node not in FRONT:
                problems.append(f"{node} imports the front end `{t}` ({', '.join(sorted(set(where[(node, t)])))})")
            if t == "service" and node not in FRONT | {"service"}:
                problems.append(f"{node} imports `service` ({', '.join(sorted(set(where[(node, t)])))})")
    if "--print" in sys.argv:
        for node in sorted(top):
            print(f"{node:12} -> {', '.join(sorted(top[node]))}")
        for pkg, g in sub.items():
            for node in sorted(g):
                print(f"{pkg}/{node:14} -> {', '.join(sorted(g[node]))}")
    for p in problems:
        print("import-graph:", p, file=sys.stderr)
    if not problems:
        print(f"import-graph: {len(top)} modules, no cycle, layering respected")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
