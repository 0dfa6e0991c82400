import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

TESTS = Path(__file__).parent
ROOT = TESTS.parent
sys.path.insert(0, str(TESTS))

# Nodes started by hand against a `blacklion controller` need their token (docs/security.md):
# the tests' external nodes share this one, named by `token_file` in their scenarios
# (``EXTERNAL``) and found by `blacklion node` in BLACKLION_NODE_TOKEN_FILE.
NODE_TOKEN = Path(tempfile.mkdtemp(prefix="blacklion-tests-")) / "node.token"
NODE_TOKEN.write_text("t" * 64 + "\n")
NODE_TOKEN.chmod(0o600)
os.environ["BLACKLION_NODE_TOKEN_FILE"] = str(NODE_TOKEN)
EXTERNAL = f'external = true\ntoken_file = "{NODE_TOKEN}"\n'


#: fixtures that take more than ~10 s (a 10-minute flat-sat, a wheel built, Yamcs started), as
#: (the module that defines them, name): every test that needs one is marked ``slow`` (as the
#: tests that take as long by themselves are, with ``@pytest.mark.slow``)
SLOW_FIXTURES = {
    ("conftest", "flatsat_pair"),
    ("test_packaging", "dist"),
    ("test_yamcs", "live"),
    ("test_report", "run_dir"),
    ("test_report", "fault_run"),
    ("test_diff", "flatsat_runs"),
}


def pytest_collection_modifyitems(config, items):
    """``slow`` on the tests that need one of SLOW_FIXTURES (``pytest -m "not slow"``)."""
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        for name in getattr(item, "fixturenames", ()):
            defs = info.name2fixturedefs.get(name, ()) if info else ()
            if any((d.func.__module__, name) in SLOW_FIXTURES for d in defs):
                item.add_marker(pytest.mark.slow)
                break


@pytest.fixture(scope="module")
def ds():
    """The flight computer's datasheet (fsw/datasheet.toml)."""
    from blacklion.fsw import datasheet

    return datasheet.load()


@pytest.fixture(scope="module")
def xml_path(tmp_path_factory, ds):
    """The XTCE mission database generated from ``ds``, in a temporary directory."""
    from blacklion.ground import xtce

    return xtce.write(tmp_path_factory.mktemp("mdb") / "blacklion.xml", ds)


@pytest.fixture
def write_scenario(tmp_path):
    """Write a scenario TOML into tmp_path (test routers importable by its nodes)."""

    def write(text: str, name: str = "scenario.toml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return write


CPP_BUILD = ROOT / "build" / "cpp"


def build_cpp(*targets: str) -> Path:
    """build/cpp configured (with this Python, for the extension modules) if it is not, then
    built incrementally (``targets``: only those); a failure fails the test with its output."""
    if not (CPP_BUILD / "CMakeCache.txt").exists():
        _cmake(
            "-S", str(ROOT / "cpp"), "-B", str(CPP_BUILD), f"-DPython3_EXECUTABLE={sys.executable}"
        )
    _cmake("--build", str(CPP_BUILD), "-j2", *(["--target", *targets] if targets else []))
    return CPP_BUILD


def _cmake(*args):
    try:
        r = subprocess.run(["cmake", *args], capture_output=True, text=True, timeout=900)
    except FileNotFoundError:
        pytest.fail("cmake not found: run `make deps cpp` (Debian packages in the Makefile)")
    if r.returncode != 0:
        pytest.fail(f"cmake {' '.join(args)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")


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


ALIEN_FSW = """#!/usr/bin/env python3
# A flight software of another board: it keeps the doorbell/ack handshake but not this
# register map (it never counts its cycles)
import os, sys
a = sys.argv
bell, ack = int(a[a.index("--doorbell") + 1]), int(a[a.index("--ack") + 1])
while os.read(bell, 1):
    os.write(ack, b"c")
"""


@pytest.fixture
def alien_fsw(tmp_path):
    """An executable that acks every doorbell and touches no register."""
    p = tmp_path / "alien-fsw"
    p.write_text(ALIEN_FSW)
    p.chmod(0o755)
    return p


FLATSAT = ROOT / "scenarios" / "flatsat.toml"


@pytest.fixture(scope="session")
def flatsat_pair(tmp_path_factory):
    """The paper's flat-sat as shipped (10 minutes of sim time), run twice side by side (one
    core each): `blacklion run` in a child process and runner.run here; the second is also the
    determinism check under load. ``[(run_dir, summary), (run_dir, summary)]``, once per
    session: tests/test_flatsat.py checks these runs, and the variants there and in
    tests/test_full_system.py compare their recordings with the first one's."""
    from blacklion import runner, scenario

    a = tmp_path_factory.mktemp("flatsat0") / "run"
    b = tmp_path_factory.mktemp("flatsat1") / "run"
    child = subprocess.Popen(
        [sys.executable, "-m", "blacklion", "run", str(FLATSAT), "--out", str(b), "--quiet"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        summary = runner.run(scenario.load(FLATSAT), a, quiet=True)
        _, err = child.communicate(timeout=300)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert summary["status"] == "completed", summary["error"]
    assert child.returncode == 0, err
    return [(a, summary), (b, json.loads((b / "summary.json").read_text()))]


def run_endpoints(run_dir: Path, proc: subprocess.Popen, timeout: float = 60.0) -> dict:
    """The run's endpoints.json once its controller has written it (atomically), while
    ``proc`` — the run — is alive; its stderr if it ends first."""
    ep = Path(run_dir) / "endpoints.json"
    deadline = time.monotonic() + timeout
    while not ep.exists():
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else "the run ended"
        assert time.monotonic() < deadline, "the run did not start"
        time.sleep(0.02)
    return json.loads(ep.read_text())


#: Debian's Chromium for Playwright: headless in a container, nothing from the network
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@contextlib.contextmanager
def browser_page(width: int, height: int):
    """A page of the system Chromium (``/usr/bin/chromium``) under Playwright, and the list of
    the page's uncaught errors; the browser is closed at the end, whatever happened."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            yield page, errors
        finally:
            browser.close()
