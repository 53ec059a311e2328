"""Fixtures shared by the recording tests."""

import pytest


@pytest.fixture
def root(tmp_path, monkeypatch):
    """A fresh datasets root, also set as MINARI_DATASETS_PATH (so minari.load_dataset sees it)."""
    path = tmp_path / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path
