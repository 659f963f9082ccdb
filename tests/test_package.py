"""What the package carries: licence, citation, type marker, changelog, docs site, logging."""

from __future__ import annotations

import importlib.util
import logging
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

import formflight as ff
from formflight.cli import main

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PAPER = ROOT / "examples" / "paper.toml"


def test_license_is_the_mit_licence_the_metadata_claims() -> None:
    project = PYPROJECT["project"]
    assert project["license"] == "MIT"
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Copyright (c) 2026 the formflight developers" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND' in text


def _cffconvert_validate(path: Path) -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).with_name("cffconvert")  # the test extra's console script
    command = str(script) if script.is_file() else shutil.which("cffconvert")
    assert command, "cffconvert is in the test extra: pip install -e '.[test]'"
    return subprocess.run(
        [command, "--validate", "-i", str(path)], capture_output=True, text=True, timeout=120
    )


def test_citation_is_valid_cff_for_this_version_and_the_paper(tmp_path: Path) -> None:
    run = _cffconvert_validate(ROOT / "CITATION.cff")
    assert run.returncode == 0, run.stdout + run.stderr
    # the validator refuses a broken file (a DOI that is not one)
    broken = tmp_path / "CITATION.cff"
    broken.write_text((ROOT / "CITATION.cff").read_text().replace("10.3390/", "doi:"))
    assert _cffconvert_validate(broken).returncode != 0
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0"
    assert cff["title"] == "formflight" and cff["license"] == "MIT"
    assert cff["version"] == ff.__version__ == PYPROJECT["project"]["version"]
    paper = cff["preferred-citation"]
    assert paper["doi"] == "10.3390/drones6100266"
    assert (paper["journal"], paper["year"], paper["volume"], paper["issue"]) == (
        "Drones",
        2022,
        6,
        10,
    )
    assert [a["family-names"] for a in paper["authors"]] == ["Gao", "Li", "Cai"]


def test_changelog_has_this_version_and_an_unreleased_section() -> None:
    text = (ROOT / "CHANGELOG.md").read_text()
    assert "Keep a Changelog" in text
    headings = re.findall(r"^## \[([^\]]+)\]", text, flags=re.M)
    assert headings[0] == "Unreleased" and ff.__version__ in headings


def test_built_wheel_and_sdist_carry_py_typed_and_the_licence(tmp_path: Path) -> None:
    """One real build (a few seconds) with the installed setuptools."""
    run = subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--outdir", str(tmp_path), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    (wheel,) = tmp_path.glob("*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        info = f"formflight-{ff.__version__}.dist-info"
        metadata = zf.read(f"{info}/METADATA").decode()
    assert "formflight/py.typed" in names
    assert f"{info}/licenses/LICENSE" in names
    assert "License-Expression: MIT" in metadata
    (sdist,) = tmp_path.glob("*.tar.gz")
    import tarfile

    with tarfile.open(sdist) as tf:
        members = {m.split("/", 1)[1] for m in tf.getnames() if "/" in m}
    assert {"LICENSE", "CITATION.cff", "CHANGELOG.md", "formflight/py.typed"} <= members


def test_docs_nav_names_existing_pages_and_every_public_module() -> None:
    """mkdocs.yml's pages exist (mkdocs build --strict in .ci/run checks their links)."""
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())

    def pages(nav: object) -> list[str]:
        if isinstance(nav, str):
            return [nav]
        if isinstance(nav, list):
            return [p for item in nav for p in pages(item)]
        if isinstance(nav, dict):
            return [p for v in nav.values() for p in pages(v)]
        return []

    spec = importlib.util.spec_from_file_location("readme_hook", ROOT / "docs" / "readme_hook.py")
    assert spec is not None and spec.loader is not None
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    listed = pages(config["nav"])
    assert {"index.md", "changelog.md"} <= set(listed) and "docs/readme_hook.py" in config["hooks"]
    for page in listed:  # a file of docs/, or a repository file the hook makes a page of
        path = ROOT / hook.PAGES[page] if page in hook.PAGES else ROOT / "docs" / page
        assert path.is_file(), page
    reports = ROOT / "docs" / "reports.md"
    assert ("reports.md" in listed) == reports.is_file()
    api = "".join((ROOT / "docs" / p).read_text() for p in listed if p.startswith("api/"))
    for module in (
        "formflight",
        "formflight.scenario",
        "formflight.engines",
        "formflight.results",
        "formflight.campaign",
        "formflight.runtime",
        "formflight.plants",
        "formflight.core",
        "formflight.gains",
        "formflight.network",
    ):
        assert f"::: {module}\n" in api, module
    extras = PYPROJECT["project"]["optional-dependencies"]
    own = [x for x in extras["test"] if x.startswith("formflight[")]
    assert own and "docs" in own[0][len("formflight[") : -1].split(",")


# ---------------------------------------------------------------------------------------
# logging: the library reports through `formflight` loggers, the CLI configures them


def test_importing_the_library_configures_no_logging() -> None:
    code = (
        "import logging, formflight, formflight.cli, formflight.runtime, formflight.campaign\n"
        "root = logging.getLogger()\n"
        "pkg = logging.getLogger('formflight')\n"
        "print(len(root.handlers), [type(h).__name__ for h in pkg.handlers], pkg.level)\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["0", "['NullHandler']", "0"]


def _check(*flags: str) -> tuple[int, str]:
    res = CliRunner().invoke(main, [*flags, "check", str(PAPER)])
    return res.exit_code, res.stderr


def test_verbose_shows_debug_lines_and_the_default_does_not() -> None:
    code, err = _check("-v")
    assert code == 0, err
    assert f"debug: formflight.scenario.read: read {PAPER}: toml" in err
    code, err = _check()
    assert code == 0 and "debug:" not in err
    # the command leaves the package logger as it found it
    logger = logging.getLogger("formflight")
    assert [type(h).__name__ for h in logger.handlers] == ["NullHandler"]
    assert logger.level == logging.NOTSET and logger.propagate


def test_quiet_silences_notices(tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = ["--vary", "simulation.duration=0.5", "--out", str(out), "--workers", "1"]
    args = ["sweep", str(PAPER), *args, "--no-progress"]
    first = CliRunner().invoke(main, args)
    assert first.exit_code == 0, first.output
    assert "1 points: 1 computed, 0 reused" in first.stderr
    again = CliRunner().invoke(main, ["-q", *args, "--force"])  # every point reused
    assert again.exit_code == 0, again.output
    assert "points:" not in again.stderr and "reused" not in again.stderr
    assert " ok " in again.stdout  # the command's own output stays


@pytest.mark.parametrize(("verbose", "quiet", "level"), [(0, False, 20), (1, False, 10)])
def test_level_for(verbose: int, quiet: bool, level: int) -> None:
    from formflight.cli.logs import level_for

    assert level_for(verbose, quiet) == level
    assert level_for(verbose, True) == logging.WARNING
