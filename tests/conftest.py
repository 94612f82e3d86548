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

# property tests: reproducible in CI (same examples every run), random locally
from hypothesis import settings as _hs  # noqa: E402

_hs.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    _hs.load_profile("ci")
