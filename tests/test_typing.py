"""The public API of the numerical core type-checks (mypy, configured in pyproject.toml)."""

from __future__ import annotations

from pathlib import Path

import pytest

api = pytest.importorskip("mypy.api")


def test_core_type_checks(monkeypatch):
    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)  # the config's file list is relative to the project root
    out, err, status = api.run(["--config-file", "pyproject.toml", "--no-incremental"])
    assert status == 0, out + err
