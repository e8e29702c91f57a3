import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def mrta_bin() -> Path:
    """The Rust CLI: $MRTA_BIN, else target/debug or target/release (make test builds it)."""
    if os.environ.get("MRTA_BIN"):
        return Path(os.environ["MRTA_BIN"])
    for profile in ("debug", "release"):
        p = REPO / "target" / profile / "mrta"
        if p.exists():
            return p
    pytest.fail("the mrta binary is missing: run `cargo build` first or set MRTA_BIN")


@pytest.fixture(scope="session")
def run(mrta_bin):
    def run(*args: str) -> str:
        out = subprocess.run([str(mrta_bin), *map(str, args)], capture_output=True, text=True, check=False)
        assert out.returncode == 0, out.stderr
        return out.stdout

    return run


@pytest.fixture(scope="session")
def small_set(run, tmp_path_factory):
    """A distance table of the bundled maze fitted to 40x40, and instances on the same map
    written by `mrta scenario gen`, with and without distances."""
    root = tmp_path_factory.mktemp("mrta")
    run("maps", "distances", REPO / "maps" / "maze-100-c10.map", "--fit", "40x40", "--out", root / "table")
    for name, extra in (("plain", []), ("full", ["--with-distances"])):
        run("scenario", "gen", "--preset", "basic", "--map", root / "table" / "map.map", "--robots", "4",
            "--tasks", "30", "--count", "6", "--seed", "5", "--out", root / name, *extra)  # fmt: skip
    return root
