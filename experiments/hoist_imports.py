"""Move the project's own function-level imports to the top of each module, where that keeps ``--help`` light.

    python experiments/hoist_imports.py [--dry-run] [FILE ...]

An import of a ``benchmark`` / ``baselines`` module inside a function moves to the top of its file when the
target is *light* (importing it, transitively at module level, pulls in none of HEAVY) or the file itself is
already heavy. Imports kept in place: heavy targets in a light file (the reason deferring exists), names the
module already binds otherwise, and imports under ``if`` / ``try`` inside a function (conditional on purpose).
Heaviness is computed statically from the module-level import graph. Run the test suite afterwards.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("benchmark", "baselines")
HEAVY = {"torch", "torchvision", "pytorch_lightning", "lightning", "mlflow", "pybullet", "ray", "faiss", "pandas",
         "matplotlib", "scipy", "cv2", "pyarrow", "sklearn", "jinja2", "psycopg", "sqlalchemy", "yaml_include"}


def module_files() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _target(node: ast.ImportFrom | ast.Import, alias: ast.alias, modules: dict) -> str:
    """The module an import binds (``from a.b import c``: ``a.b.c`` when that is a module, else ``a.b``)."""
    if isinstance(node, ast.Import):
        return alias.name
    base = node.module or ""
    return f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base


def top_level_imports(tree: ast.Module, modules: dict) -> set[str]:
    """Modules imported when the module is imported: statements outside functions and classes' methods."""
    out = set()

    def walk(body):
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue
            if isinstance(node, (ast.Import, ast.ImportFrom)) and not (isinstance(node, ast.ImportFrom) and node.level):
                out.update(_target(node, a, modules) for a in node.names)
            for field in ("body", "orelse", "finalbody", "handlers"):
                sub = getattr(node, field, None)
                if isinstance(sub, list):
                    walk(sub)
    walk(tree.body)
    return out


def heavy_modules(modules: dict) -> set[str]:
    edges = {m: top_level_imports(ast.parse(p.read_text()), modules) for m, p in modules.items()}
    heavy = set()
    changed = True
    while changed:
        changed = False
        for m, targets in edges.items():
            if m in heavy:
                continue
            parents = {m.rsplit(".", i)[0] for i in range(1, m.count(".") + 1)}  # importing a.b.c runs a and a.b
            roots = {t.split(".")[0] for t in targets}
            if roots & HEAVY or (targets | parents) & heavy:
                heavy.add(m)
                changed = True
    return heavy


def function_imports(tree: ast.Module):
    """(import node) directly in a function body (not under if/try/with/loops), own packages only."""
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in fn.body:
                if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] in PACKAGES:
                    yield fn, node
                elif isinstance(node, ast.Import) and all(a.name.split(".")[0] in PACKAGES for a in node.names):
                    yield fn, node


def module_bindings(tree: ast.Module) -> dict[str, str]:
    """Top-level names -> what binds them ("import:<module>:<name>" or "other")."""
    out = {}
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            for a in node.names:
                out[a.asname or a.name] = f"import:{node.module}:{a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                out[a.asname or a.name.split(".")[0]] = f"import:{a.name}:"
        elif isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef)):
            out[node.name] = "other"
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                for n in ast.walk(t):
                    if isinstance(n, ast.Name):
                        out[n.id] = "other"
    return out


def hoist(path: Path, modules: dict, heavy: set[str], dry: bool) -> int:
    text = path.read_text()
    tree = ast.parse(text)
    me = next(m for m, p in modules.items() if p == path)
    file_heavy = me in heavy
    bound = module_bindings(tree)
    lines = text.split("\n")
    remove: set[int] = set()
    adds: dict[str, set[tuple[str, str | None]]] = {}  # module -> {(name, asname)} for from-imports
    plain: set[str] = set()
    moved = 0
    for fn, node in function_imports(tree):
        targets = [_target(node, a, modules) for a in node.names]
        if not file_heavy and any(t in heavy for t in targets):
            continue
        if any(t == me or t.startswith(me + ".") and me in ("benchmark", "baselines") for t in targets):
            continue
        ok = True
        for a in node.names:
            name = a.asname or (a.name if isinstance(node, ast.ImportFrom) else a.name.split(".")[0])
            want = f"import:{node.module}:{a.name}" if isinstance(node, ast.ImportFrom) else f"import:{a.name}:"
            if name in bound and bound[name] != want:
                ok = False
        if not ok:
            continue
        remove.update(range(node.lineno - 1, node.end_lineno))
        for a in node.names:
            if isinstance(node, ast.ImportFrom):
                if bound.get(a.asname or a.name) != f"import:{node.module}:{a.name}":
                    adds.setdefault(node.module, set()).add((a.name, a.asname))
            elif bound.get(a.asname or a.name.split(".")[0]) != f"import:{a.name}:":
                plain.add(a.name if a.asname is None else f"{a.name} as {a.asname}")
        moved += 1
    if not moved:
        return 0
    # existing top-level from-imports of the same modules take the new names
    new_lines = list(lines)
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module in adds and not node.level:
            names = {(a.name, a.asname) for a in node.names} | adds.pop(node.module)
            stmt = _from_stmt(node.module, names)
            for i in range(node.lineno - 1, node.end_lineno):
                new_lines[i] = None
            new_lines[node.lineno - 1] = stmt
    extra = [_from_stmt(m, names) for m, names in sorted(adds.items())] + [f"import {p}" for p in sorted(plain)]
    for i in remove:
        new_lines[i] = None
    last_import = max((n.end_lineno for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))), default=None)
    if last_import is None:  # after the docstring
        last_import = tree.body[0].end_lineno if tree.body and isinstance(tree.body[0], ast.Expr) else 0
        extra = [""] + extra
    out = []
    for i, ln in enumerate(new_lines):
        if ln is not None:
            out.append(ln)
        if i == last_import - 1:
            out.extend(extra)
    result = _tidy("\n".join(out))
    if not dry:
        path.write_text(result)
    print(f"{path.relative_to(ROOT)}: {moved} moved")
    return moved


def _from_stmt(module: str, names) -> str:
    parts = sorted(f"{n} as {a}" if a else n for n, a in names)
    stmt = f"from {module} import {', '.join(parts)}"
    if len(stmt) <= 120:
        return stmt
    body, line, lines = "", f"from {module} import (", []
    for p in parts:
        if len(line) + len(p) + 2 > 118:
            lines.append(line.rstrip())
            line = " " * (len(f"from {module} import (")) 
        line += p + ", "
    lines.append(line.rstrip(", ") + ")")
    return "\n".join(lines)


def _tidy(text: str) -> str:
    """Drop blank lines left right after a ``def`` line or a docstring's first line by removed imports."""
    lines = text.split("\n")
    out = []
    for i, ln in enumerate(lines):
        if ln.strip() == "" and out and i + 1 < len(lines):
            prev, nxt = out[-1], lines[i + 1]
            if prev.rstrip().endswith(":") and prev.lstrip().startswith(("def ", "async def ")):
                continue
            if prev.strip() == "" and nxt.startswith("    ") and len(out) > 1 and out[-2].startswith("    "):
                continue
        out.append(ln)
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*")
    ap.add_argument("--dry-run", action="store_true")
    ap.add_argument("--numpy-is-heavy", action="store_true",
                    help="count numpy as heavy too (the command modules: `--help` imports them all)")
    args = ap.parse_args()
    modules = module_files()
    if args.numpy_is_heavy:
        HEAVY.add("numpy")
    heavy = heavy_modules(modules)
    files = [Path(f).resolve() for f in args.files] or list(modules.values())
    total = sum(hoist(f, modules, heavy, args.dry_run) for f in files)
    print(f"{total} imports moved; heavy modules: {len(heavy)} of {len(modules)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
