"""Declared dependencies: every import of the library and the scripts is declared in pyproject
(deptry), so a fresh install cannot miss one (issue 9: scipy was imported but not declared)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _deptry(*args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("deptry", path=str(Path(sys.executable).parent)) or shutil.which("deptry")
    if exe is None:
        pytest.fail("deptry is not installed: pip install -e '.[test]'")
    return subprocess.run([exe, ".", "--no-ansi", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)  # fmt: skip


def test_every_import_is_declared() -> None:
    r = _deptry()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "No dependency issues found" in r.stdout + r.stderr


def test_an_undeclared_import_fails_the_check(tmp_path: Path) -> None:
    """The check has teeth: the real pyproject without its scipy line fails, naming scipy."""
    text = (ROOT / "pyproject.toml").read_text()
    lines = [ln for ln in text.splitlines() if not ln.strip().startswith('"scipy')]
    assert len(lines) == len(text.splitlines()) - 1, "pyproject.toml declares scipy once"
    cfg = tmp_path / "pyproject.toml"
    cfg.write_text("\n".join(lines) + "\n")
    r = _deptry("--config", str(cfg))
    out = r.stdout + r.stderr
    assert r.returncode != 0
    assert "hil/validate/paper.py" in out and "'scipy'" in out, out
