"""Shared fixtures: the authors' DFNet files in ../shared and the hrapr binary."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def dfnet() -> Path:
    shared = Path(os.environ.get("HRAPR_SHARED", ROOT.parent / "shared"))
    d = shared / "data" / "hr-apr-results" / "DFNet"
    if not d.is_dir():
        pytest.skip(f"the authors' DFNet files are not at {d} (set HRAPR_SHARED)")
    return d


@pytest.fixture(scope="session")
def hrapr_exe() -> str:
    """The `hrapr` binary: HRAPR_BIN, else target/{debug,release}/hrapr, else PATH."""
    given = os.environ.get("HRAPR_BIN")
    candidates = [given] if given else [
        str(ROOT / "target" / "debug" / "hrapr"),
        str(ROOT / "target" / "release" / "hrapr"),
        shutil.which("hrapr") or "",
    ]
    exe = next((c for c in candidates if c and Path(c).is_file()), None)
    if exe is None:
        if given:
            pytest.fail(f"HRAPR_BIN={given} does not exist")
        pytest.skip("no hrapr binary (cargo build -p hrapr-cli, or set HRAPR_BIN)")
    return exe


@pytest.fixture(scope="session")
def hrapr_cli(hrapr_exe):
    """Runs the `hrapr` binary."""

    def run(*args: str) -> str:
        out = subprocess.run([hrapr_exe, *args], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        return out.stdout

    return run
