"""Shared fixtures: the project's FMUs are built once per test session."""
from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from helixcosim.cosim.build import FMUS, build_fmu


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder the FMUs are built into (lazily, by :func:`fmu_path`)."""
    return tmp_path_factory.mktemp("fmus")


@pytest.fixture(scope="session")
def fmu_path(fmu_dir: Path):
    """``fmu_path("HelixPlant")`` builds that FMU once per session and returns its path."""
    cache: dict[str, Path] = {}

    def get(model: str) -> Path:
        if model not in cache:
            cache[model] = build_fmu(FMUS[model], fmu_dir)
        return cache[model]

    return get


@pytest.fixture
def private_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private ``tempfile.tempdir`` for the test: the units extract their FMUs here, so it is
    empty again once a run has freed them (a leaked extraction shows up as a leftover)."""
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d
