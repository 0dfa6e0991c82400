import os
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).parent
ROOT = TESTS.parent
sys.path.insert(0, str(TESTS))


@pytest.fixture
def write_scenario(tmp_path):
    """Write a scenario TOML into tmp_path (test routers importable by its nodes)."""

    def write(text: str, name: str = "scenario.toml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return write


def pythonpath_env() -> str:
    return f'env = {{ PYTHONPATH = "{TESTS}" }}'


@pytest.fixture(autouse=True)
def _no_stray_env(monkeypatch):
    for k in ("BLACKLION_INJECT_DELAY_MS", "BLACKLION_INJECT_SUBSCRIBE_DELAY_MS"):
        monkeypatch.delenv(k, raising=False)
    os.environ.setdefault("PYTHONHASHSEED", "0")


@pytest.fixture
def procs():
    """Processes a test starts by hand (``procs.append(Popen(...))``): killed at its end, pass
    or fail, so no controller or node outlives the test."""
    started = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
            p.wait()
