import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SETSYNTH_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="session")
def reference(tmp_path_factory):
    """The reference scenario built once per test session."""
    from setsynth.pipeline import build
    out = tmp_path_factory.mktemp("ref") / "paper_fig3.h5"
    return build(DATA / "paper_fig3.yaml", out, progress=None)
