"""Fixtures of the spm_scan tests: one file of every kind the project writes."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.spm_scan.every_file import write_every_file


@pytest.fixture(scope="session")
def every_file(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One small file of each kind (:data:`tests.spm_scan.every_file.KINDS`), made once."""
    return write_every_file(tmp_path_factory.mktemp("every-file"))
