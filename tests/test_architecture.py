"""The model/view boundary: core/ must work with Qt and GL absent (see DESIGN.md).

Checked twice, as napari does: by importing every core module in a process where the GUI
libraries cannot be imported (catches imports done at run time of the import, however
indirect), and by import-linter's contracts in pyproject.toml (catches imports anywhere in
the code, also inside functions never called).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GUI_PACKAGES = ("PySide6", "pyqtgraph", "moderngl", "OpenGL")

# Run in a fresh interpreter: a finder placed first on sys.meta_path refuses the GUI packages,
# then every module of core is imported. Prints one line per failure.
_IMPORT_ALL = """
import importlib, pkgutil, sys, traceback
BLOCKED = set(sys.argv[1].split(","))

class Refuse:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked: core must not import GUI packages")
        return None

sys.meta_path.insert(0, Refuse())
import core
names = ["core"] + [m.name for m in pkgutil.walk_packages(core.__path__, "core.")]
failed = 0
for name in names:
    try:
        importlib.import_module(name)
    except BaseException:
        failed += 1
        print(f"--- {name}:\\n{traceback.format_exc()}")
leaked = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
if leaked:
    failed += 1
    print("--- GUI modules got imported anyway:", leaked)
print(f"imported {len(names)} modules, {failed} failures")
sys.exit(1 if failed else 0)
"""


def _python_dirs(package: Path) -> list[Path]:
    """Folders under ``package`` that hold Python files."""
    return sorted({p.parent for p in package.rglob("*.py") if "__pycache__" not in p.parts})


def test_every_core_folder_is_a_regular_package():
    # pkgutil and import-linter both skip folders without __init__.py, so such a folder
    # would escape the two checks below.
    missing = [str(d.relative_to(ROOT)) for d in _python_dirs(ROOT / "core")
               if not (d / "__init__.py").exists()]
    assert not missing, f"add an __init__.py to: {', '.join(missing)}"


def test_core_imports_without_gui_packages():
    proc = subprocess.run(
        [sys.executable, "-c", _IMPORT_ALL, ",".join(GUI_PACKAGES)],
        cwd=ROOT, capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _lint_config(tmp_path: Path) -> Path:
    """pyproject's import-linter section, less the root packages that do not exist yet.

    import-linter refuses a root package it cannot find; app/ and viewers/ start as empty
    folders, so until they hold an __init__.py their contracts are left out.
    """
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    present = [p for p in cfg["root_packages"] if (ROOT / p / "__init__.py").exists()]
    assert "core" in present
    contracts = [c for c in cfg["contracts"] if set(c.get("source_modules", [])) <= set(present)]

    def toml(value) -> str:  # enough TOML for import-linter's settings
        if isinstance(value, bool):
            return str(value).lower()
        if isinstance(value, list):
            return "[" + ", ".join(toml(v) for v in value) + "]"
        return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"') + '"'

    settings = {k: v for k, v in cfg.items() if k != "contracts"} | {"root_packages": present}
    lines = ["[tool.importlinter]"] + [f"{k} = {toml(v)}" for k, v in settings.items()]
    for c in contracts:
        lines += ["", "[[tool.importlinter.contracts]]"] + [f"{k} = {toml(v)}" for k, v in c.items()]
    path = tmp_path / "importlinter.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_import_linter_contracts_hold(tmp_path):
    exe = Path(sys.executable).parent / "lint-imports"
    exe = str(exe) if exe.exists() else shutil.which("lint-imports")
    assert exe, "lint-imports not found: run ./scripts/setup (import-linter is in the test extra)"
    config = _lint_config(tmp_path)
    proc = subprocess.run(
        [exe, "--config", str(config), "--no-cache"],
        cwd=ROOT, capture_output=True, text=True, timeout=240,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "broken" in proc.stdout and " 0 broken" in proc.stdout, proc.stdout
