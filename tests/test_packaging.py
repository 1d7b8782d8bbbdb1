"""What ``pip install`` puts into site-packages, and the README commands CI runs."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    tomllib = pytest.importorskip("tomli")


def test_every_installed_package_is_under_formation_env():
    """Nothing named ``agents`` (or anything else) lands at the top of site-packages."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages = cfg["packages"]
    assert "formation_env.agents" in packages
    outside = [p for p in packages if p != "formation_env" and not p.startswith("formation_env.")]
    assert outside == []
    assert cfg["package-dir"]["formation_env.agents"] == "agents"


def test_agents_import_from_the_package_namespace():
    from formation_env.agents import make_policy

    assert callable(make_policy)
    assert importlib.util.find_spec("formation_env.agents").origin.endswith("agents/__init__.py")


def test_readme_commands_as_ci_runs_them():
    spec = importlib.util.spec_from_file_location("readme_command", ROOT / ".ci" / "readme_command.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    setup = mod.command("setup")
    assert "python -m venv" in setup and 'pip install -e ".[dev]"' in setup
    assert "formation-env demo" not in setup  # CI skips the demo's training
    assert mod.command("tests").startswith("python -m pytest")
