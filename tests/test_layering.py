"""The arrows of DESIGN.md, read from the source: which seajax modules import which.

Every module under `seajax/` is parsed with `ast` (nothing is imported), and every
`import` / `from ... import` in it, at the top or inside a function, a class or an `if`,
is resolved to the absolute module it names. A name imported from a package counts as
that package's submodule when one of that name exists (`from .. import _params` imports
`seajax._params`), else as the package itself (`from .. import simulate` reads the
top-level `seajax` namespace).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "seajax"

# the entry points, which may import the top-level package
TOP_LEVEL_OK = {"seajax", "seajax.cli"}

# (package, packages it must not import, packages it may import; None: no restriction)
RULES = {
    "ident": ("seajax.ident", ("seajax._tune", "seajax._design", "seajax._report"), None),
    "control": ("seajax._control", ("seajax._design", "seajax._tune"), None),
    "plant": (
        "seajax._plant",
        ("seajax._control", "seajax._tune", "seajax._design", "seajax.ident"),
        None,
    ),
    "linalg": (
        "seajax._linalg",
        None,
        ("seajax._linalg", "seajax._xla", "seajax._precision", "seajax._jit"),
    ),
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _exists(module: str) -> bool:
    base = ROOT.parent.joinpath(*module.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _imports(path: Path) -> list[tuple[int, str]]:
    """`(line, absolute module)` of every import in the file at `path`."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module or ""
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                out.append((node.lineno, sub if _exists(sub) else module))
    return out


def _modules():
    return sorted(ROOT.rglob("*.py"))


def _where(path: Path, line: int) -> str:
    return f"{path.relative_to(ROOT.parent)}:{line}"


def test_the_parser_sees_every_kind_of_import():
    """The resolution itself: relative, absolute, function-local, package vs submodule."""
    imports = dict((m, line) for line, m in _imports(ROOT / "ident" / "_generate.py"))
    assert "seajax._plant.simulate" in imports and "seajax._params" in imports
    imports = [m for _, m in _imports(ROOT / "ident" / "__init__.py")]
    assert "seajax.ident._arx" in imports
    assert len(_modules()) > 40


def test_no_module_imports_the_top_level_package():
    """Only the entry points (`seajax/__init__.py`, `cli.py`) import `seajax` itself."""
    bad = [
        f"{_where(path, line)} imports the top-level package"
        for path in _modules()
        if _module_name(path) not in TOP_LEVEL_OK
        for line, module in _imports(path)
        if module == "seajax"
    ]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("rule", sorted(RULES))
def test_arrows_point_one_way(rule):
    package, forbidden, allowed = RULES[rule]
    bad = []
    for path in _modules():
        if not _within(_module_name(path), package):
            continue
        for line, module in _imports(path):
            if not _within(module, "seajax"):
                continue
            if forbidden is not None and any(_within(module, f) for f in forbidden):
                bad.append(f"{_where(path, line)} imports {module}")
            if allowed is not None and not any(_within(module, a) for a in allowed):
                bad.append(f"{_where(path, line)} imports {module} (allowed: {allowed})")
    assert not bad, f"{package} must not import:\n" + "\n".join(bad)


def test_import_seajax_leaves_identification_and_ode_solving_for_first_use():
    """`import seajax` is the start of every command: identification (SciPy, optimistix)
    and diffrax load when first used, including through the top-level names built on
    them (`seajax.bench_record`, `seajax.tune_on_model`, ...)."""
    import os
    import subprocess
    import sys

    script = (
        "import sys, seajax\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('scipy', 'optimistix', 'diffrax') or m.startswith('seajax.ident')))\n"
        "seajax.bench_record, seajax.tune_on_model\n"
        "print('seajax.ident' in sys.modules)\n"
    )
    env = {**os.environ, "SEAJAX_CACHE_DIR": "off"}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    first, second = out.stdout.splitlines()[:2]
    assert first == "[]", first
    assert second == "True"
