#!/usr/bin/env python3
"""The server's module graph (`server/src/`), and its import circles.

A module is a top-level file or folder of `server/src/` (`supervisor`, `api`, `cli`, ...); an
edge `a -> b` is any `crate::b` path in `a`'s code, `use crate::{b, ...}` included, comments and
`#[cfg(test)]` modules excluded (tests may reach across). Prints the edges and every circle,
and exits 1 if there is one. Run: `python3 scripts/server-module-graph.py`.
"""
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent / "server" / "src"
SKIP = {"main"}  # the crate root declares every module; it is not a module of its own


def module_of(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT)
    return rel.parts[0].removesuffix(".rs")


def strip(text: str) -> str:
    """Drops comments and the `#[cfg(test)]` module at the end of a file."""
    text = re.sub(r"//[^\n]*", "", text)
    m = re.search(r"#\[cfg\(test\)\]\s*mod tests\b", text)
    return text[: m.start()] if m else text


def uses(text: str, modules: set[str]) -> set[str]:
    found = set(re.findall(r"\bcrate::(\w+)", text))
    for group in re.findall(r"\buse crate::\{([^;]*)\}", text):
        found |= {g.split("::")[0].strip() for g in group.split(",")}
    return found & modules


def main() -> int:
    files = [p for p in ROOT.rglob("*.rs")]
    modules = {module_of(p) for p in files} - SKIP
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for p in files:
        m = module_of(p)
        if m in SKIP:
            continue
        graph[m] |= uses(strip(p.read_text()), modules) - {m}
    for m in sorted(graph):
        print(f"{m} -> {', '.join(sorted(graph[m])) or '-'}")
    # Circles: strongly connected components with more than one module (Tarjan).
    index, low, stack, on, sccs, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                on.discard(w)
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                sccs.append(sorted(scc))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    for scc in sccs:
        print("circle:", " <-> ".join(scc))
    if not sccs:
        print("no import circles")
    return 1 if sccs else 0


if __name__ == "__main__":
    sys.exit(main())
