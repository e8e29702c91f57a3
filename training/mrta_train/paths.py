"""Where the repository's files are: configs and the suite name paths from its root."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RELEASE_BIN = REPO / "target" / "release" / "mrta"  # the mrta binary `cargo build --release` writes


def repo_path(p: str | Path) -> Path:
    """A path from a config: absolute, or relative to the repository root."""
    return Path(p) if Path(p).is_absolute() else REPO / p
