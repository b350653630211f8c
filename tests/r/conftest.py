"""The R cross-check harness: Debian's R (``r-base-core``), afex, lme4, emmeans, jsonlite, metafor.

Never installs anything itself (``make test-tools`` does, as root). Without Rscript or one of
the packages the tests skip, unless HCBENCH_REQUIRE_R=1 (set by CI), which makes that a
failure.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

SCRIPTS = Path(__file__).parent / "scripts"
R_PACKAGES = ("afex", "lme4", "emmeans", "jsonlite", "metafor")
DEBIAN_PACKAGES = (
    "r-base-core r-cran-afex r-cran-lme4 r-cran-emmeans r-cran-jsonlite r-cran-metafor"
)
#: Loading afex and lme4 takes a few seconds; a mixed-model script on the test study ~10 s.
RSCRIPT_TIMEOUT_S = 300


def _missing_r() -> str | None:
    """Why R cannot run the cross-check, or None when it can."""
    rscript = shutil.which("Rscript")
    if rscript is None:
        return "Rscript is not installed"
    wanted = ", ".join(f'"{p}"' for p in R_PACKAGES)
    probe = subprocess.run(
        [
            rscript,
            "-e",
            f"cat(Filter(function(p) !requireNamespace(p, quietly = TRUE), c({wanted})))",
        ],
        capture_output=True,
        text=True,
        timeout=RSCRIPT_TIMEOUT_S,
        check=False,
    )
    if probe.returncode != 0:
        return f"Rscript does not run ({probe.stderr.strip()[-300:]})"
    if probe.stdout.strip():
        return f"R lacks the packages {probe.stdout.strip()}"
    return None


class Rscript:
    """Runs a script of tests/r/scripts on an export directory and returns its JSON."""

    def __init__(self, executable: str) -> None:
        self.executable = executable

    def run(self, script: str, export_dir: Path, *options: str) -> Any:
        """``options``: the script's ``--name=value`` arguments (e.g. ``--measures=a,b``)."""
        out = export_dir / f"{Path(script).stem}.r.json"
        done = subprocess.run(
            [self.executable, str(SCRIPTS / script), str(export_dir), str(out), *options],
            capture_output=True,
            text=True,
            timeout=RSCRIPT_TIMEOUT_S,
            check=False,
        )
        assert done.returncode == 0, f"{script} failed:\n{done.stdout}\n{done.stderr}"
        return json.loads(out.read_text())


@pytest.fixture(scope="session")
def rscript() -> Rscript:
    problem = _missing_r()
    if problem is not None:
        message = (
            f"{problem}: install R and the packages with `apt-get install {DEBIAN_PACKAGES}` "
            "(make test does this when run as root)."
        )
        if os.environ.get("HCBENCH_REQUIRE_R") == "1":
            pytest.fail(message + " HCBENCH_REQUIRE_R=1 makes this a failure.")
        pytest.skip(message)
    return Rscript(shutil.which("Rscript") or "Rscript")
