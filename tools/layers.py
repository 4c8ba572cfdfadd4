#!/usr/bin/env python3
"""Checks the library's module map: no import cycle (file level and folder level) and no import
that points up the layer order of ARCHITECTURE.md.

A dependency is any `crate::a::b` path in a file of src/ (a `use` or an inline path), and
`super::x` resolved against the file's module. Comments and string literals are not read. Test
code (`#[cfg(test)] mod tests`, src/**/tests.rs) is left out: tests may reach anywhere.
Exit status 1 when a cycle or an upward import is found; the report lists each.

    python3 tools/layers.py [--verbose]
"""
import os
import re
import sys

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
SRC = os.path.join(ROOT, "src")

# The layer order, bottom first; a module may import its own layer and the ones below.
# Read from the table in ARCHITECTURE.md (lines "| N | `a`, `b` | ..."), so the document and the
# check cannot drift apart.
def layers():
    order = {}
    with open(os.path.join(ROOT, "ARCHITECTURE.md")) as f:
        for line in f:
            m = re.match(r"\|\s*(\d+)\s*\|([^|]*)\|", line)
            if not m:
                continue
            for name in re.findall(r"`([a-z_0-9/]+)`", m.group(2)):
                order[name] = int(m.group(1))
    return order


def modules():
    """module path (tuple) -> file"""
    out = {}
    for dirpath, _, files in os.walk(SRC):
        rel = os.path.relpath(dirpath, SRC)
        if rel.startswith("bin"):
            continue
        for f in files:
            if not f.endswith(".rs"):
                continue
            parts = [] if rel == "." else rel.split(os.sep)
            stem = f[:-3]
            if stem in ("lib", "mod"):
                mod = tuple(parts)
            else:
                mod = tuple(parts + [stem])
            if mod and mod[-1] == "tests":
                continue
            out[mod] = os.path.join(dirpath, f)
    return out


def strip(text):
    text = re.sub(r"//[^\n]*", "", text)
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    text = re.sub(r'r#"(?:.|\n)*?"#', '""', text)
    text = re.sub(r'"(?:\\.|[^"\\])*"', '""', text)
    # test modules
    m = re.search(r"#\[cfg\(test\)\]\s*mod\s+\w+\s*\{", text)
    if m:
        text = text[: m.start()]
    return text


def resolve(mod, is_dir_mod, path, mods):
    """The module a `crate::...` / `super::...` path names: its longest known prefix."""
    if path[0] == "crate":
        base, rest = (), path[1:]
    elif path[0] == "super":
        base, rest = mod, path
        while rest and rest[0] == "super":
            base = base[:-1]
            rest = rest[1:]
    elif path[0] == "self":
        base, rest = mod, path[1:]
    else:
        return None
    full = base + tuple(rest)
    for n in range(len(full), 0, -1):
        if full[:n] in mods:
            return full[:n]
    return None


def expand_use(body):
    """`a::{b, c::{d}}` -> [a::b, a::c::d] (segments only)."""
    body = re.sub(r"\s+", "", body)
    out = []

    def walk(prefix, s):
        i = s.find("{")
        if i < 0:
            out.append(prefix + s)
            return
        head, inner = s[:i], s[i + 1 : s.rindex("}")]
        depth, cur, parts = 0, "", []
        for ch in inner:
            if ch == "," and depth == 0:
                parts.append(cur)
                cur = ""
                continue
            depth += ch == "{"
            depth -= ch == "}"
            cur += ch
        parts.append(cur)
        for p in parts:
            if p:
                walk(prefix + head, p)

    walk("", body)
    return out


def edges(mods):
    e = {m: set() for m in mods}
    for mod, path in mods.items():
        is_dir = os.path.basename(path) in ("mod.rs", "lib.rs")
        text = strip(open(path).read())
        paths = []
        for u in re.finditer(r"\buse\s+([^;]+);", text):
            for p in expand_use(u.group(1)):
                paths.append(p)
        for p in re.finditer(r"\b((?:crate|super)(?:::\w+)+)", text):
            paths.append(p.group(1))
        for p in paths:
            segs = [s for s in p.split("::") if s and s not in ("*",)]
            segs = [s.split(" as ")[0] for s in segs]
            if not segs or segs[0] not in ("crate", "super", "self"):
                continue
            target = resolve(mod, is_dir, segs, mods)
            if target is not None and target != mod and target != ():
                # a file using its own folder's mod.rs items, or a child module: not a dependency
                # across layers, but still an edge for cycles
                e[mod].add(target)
    return e


def sccs(graph):
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]
    sys.setrecursionlimit(10000)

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
                out.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def name(m):
    return "::".join(m) if m else "crate"


def top(m):
    return m[0] if m else ""


def main():
    verbose = "--verbose" in sys.argv
    mods = modules()
    e = edges(mods)
    # file level: an edge from a parent mod.rs to its own children (declaring / re-exporting
    # them) is structure, not a dependency
    file_graph = {
        a: {b for b in bs if not (len(b) > len(a) and b[: len(a)] == a)} for a, bs in e.items()
    }
    folder_graph = {}
    for a, bs in e.items():
        for b in bs:
            if top(a) and top(b) and top(a) != top(b):
                folder_graph.setdefault(top(a), set()).add(top(b))
    bad = 0
    file_cycles = sccs(file_graph)
    folder_cycles = sccs(folder_graph)
    print(f"modules: {len(mods)}, imports: {sum(len(v) for v in file_graph.values())}")
    print(f"file-level cycles: {len(file_cycles)}")
    for c in file_cycles:
        bad += 1
        print("  cycle: " + " <-> ".join(name(m) for m in c))
    print(f"folder-level cycles: {len(folder_cycles)}")
    for c in folder_cycles:
        bad += 1
        print("  cycle: " + " <-> ".join(c))
    order = layers()
    up = []
    for a, bs in sorted(folder_graph.items()):
        for b in sorted(bs):
            la, lb = order.get(a), order.get(b)
            if la is None or lb is None:
                up.append(f"  {a} -> {b}: {a if la is None else b} has no layer in ARCHITECTURE.md")
            elif lb > la:
                why = sorted(
                    name(x) + " -> " + name(y)
                    for x, ys in e.items()
                    for y in ys
                    if top(x) == a and top(y) == b
                )
                up.append(f"  {a} (layer {la}) -> {b} (layer {lb}): " + "; ".join(why[:4]))
    print(f"upward imports: {len(up)}")
    for u in up:
        bad += 1
        print(u)
    if verbose:
        for a in sorted(folder_graph):
            print(f"{a} -> {', '.join(sorted(folder_graph[a]))}")
    print("ok" if bad == 0 else f"FAILED: {bad} problems")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
