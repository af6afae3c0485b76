"""Which ``cosim`` modules a numba kernel module compiles in, and their kernel digests.

numba's on-disk cache of a kernel is keyed on the kernel's own file; functions and constants it
takes from other modules are compiled in without a trace. So a kernel module declares
``NUMBA_DEPENDS = {module: digest}`` and ``tests/nav/test_kernels.py`` checks the declaration
against :func:`compiled_in` and :func:`kernel_digest`.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.util
import inspect
from pathlib import Path

from numba.core.extending import _Intrinsic
from numba.core.registry import CPUDispatcher

ROOT = Path(__file__).resolve().parents[2] / "cosim"


def kernel_modules() -> list[str]:
    """Every ``cosim`` module that defines a numba kernel."""
    out = []
    for path in sorted(ROOT.rglob("*.py")):
        if "numba.njit" in path.read_text(encoding="utf-8"):
            rel = path.relative_to(ROOT.parent).with_suffix("")
            out.append(".".join(p for p in rel.parts if p != "__init__"))
    return out


def _njit_functions(tree: ast.Module) -> list[ast.FunctionDef]:
    return [
        node
        for node in tree.body
        if isinstance(node, ast.FunctionDef)
        and any("njit" in ast.unparse(d) for d in node.decorator_list)
    ]


def compiled_in(module: str) -> set[str]:
    """The ``cosim`` modules whose names the kernels of ``module`` (or its module-level
    assignments, which kernels read as constants) refer to."""
    path = Path(importlib.import_module(module).__file__ or "")
    tree = ast.parse(path.read_text(encoding="utf-8"))
    source_of: dict[str, str] = {}  # local name -> cosim module it comes from
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("cosim"):
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                is_module = (
                    importlib.util.find_spec(sub) is not None if _pkg(node.module) else False
                )
                source_of[a.asname or a.name] = sub if is_module else str(node.module)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("cosim"):
                    source_of[a.asname or a.name] = a.name
    used: set[str] = set()
    scopes: list[ast.AST] = list(_njit_functions(tree))
    scopes += [n for n in tree.body if isinstance(n, ast.Assign | ast.AnnAssign)]
    for scope in scopes:
        used |= {n.id for n in ast.walk(scope) if isinstance(n, ast.Name)}
    return {source_of[name] for name in used if name in source_of} - {module}


def _pkg(name: str | None) -> bool:
    spec = importlib.util.find_spec(name or "")
    return spec is not None and spec.submodule_search_locations is not None


def kernel_digest(module: str) -> str:
    """What the kernels of ``module`` compile from it: the source of each kernel, the numeric
    module constants and its own ``NUMBA_DEPENDS`` (so the digest is transitive); the whole
    file where it defines intrinsics (their code generation is Python of any kind); 16 hex."""
    mod = importlib.import_module(module)
    h = hashlib.sha256()
    if any(isinstance(v, _Intrinsic) and v._defn.__module__ == module for v in vars(mod).values()):
        h.update(Path(mod.__file__ or "").read_bytes())
    for name, value in sorted(vars(mod).items()):
        if isinstance(value, CPUDispatcher) and value.py_func.__module__ == module:
            h.update(f"def {name}:{inspect.getsource(value.py_func)}".encode())
        elif isinstance(value, int | float) and not name.startswith("__"):
            h.update(f"{name}={value!r}".encode())
    for dep, digest in sorted(getattr(mod, "NUMBA_DEPENDS", {}).items()):
        h.update(f"{dep}:{digest}".encode())
    return h.hexdigest()[:16]
