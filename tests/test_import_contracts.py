"""Import directions (docs/architecture.md): the import-linter contracts in pyproject.toml hold,
and they fail when a forbidden import is added (checked on a copy of the packages)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hil", "plant", "vcu_sim", "calib", "dbc")


def _lint_imports(cwd: Path, pythonpath: Path | None = None) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.fail("import-linter is not installed: pip install -e '.[test]'")
    env = {**os.environ, "PYTHONPATH": str(pythonpath)} if pythonpath else None
    return subprocess.run([exe, "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=120)  # fmt: skip


def test_contracts_are_kept() -> None:
    r = _lint_imports(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout


def _copy(tmp_path: Path) -> Path:
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tmp_path / name,
                        ignore=shutil.ignore_patterns("__pycache__", "data"))  # fmt: skip
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


@pytest.mark.parametrize(
    ("module", "line", "contract", "n_broken"),
    [
        ("plant/battery.py", "import hil.errors", "plant and vcu_sim import nothing", 1),
        ("plant/battery.py", "import vcu_sim.vcu", "plant and vcu_sim are independent", 1),
        # vcu_sim imports calib, so calib importing plant also links vcu_sim to plant
        ("calib/maps.py", "import plant.vehicle", "calib imports neither plant nor vcu_sim", 2),
        ("hil/can/bus.py", "import hil.rig.nodes", "import downwards only", 1),
        ("hil/rig/runner.py", "import hil.commands._common", "import downwards only", 1),
    ],
)
def test_a_forbidden_import_breaks_a_contract(tmp_path: Path, module: str, line: str,
                                              contract: str, n_broken: int) -> None:  # fmt: skip
    root = _copy(tmp_path)
    path = root / module
    path.write_text(path.read_text() + f"\n{line}  # added by the test\n")
    r = _lint_imports(root, pythonpath=root)
    assert r.returncode != 0, r.stdout
    assert f"{n_broken} broken" in r.stdout
    broken = [ln for ln in r.stdout.splitlines() if ln.endswith("BROKEN")]
    assert broken and contract in " ".join(r.stdout.split()), r.stdout
    assert module.removesuffix(".py").replace("/", ".") in r.stdout
