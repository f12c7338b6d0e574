from __future__ import annotations

from pathlib import Path

import pytest

from mcaplace.cli import main as cli_main

DATA = Path(__file__).parent / "data"
SAMPLE = DATA / "nordland"
SHARED = Path(__file__).resolve().parents[2] / "shared"
NORDLAND = SHARED / "data" / "nordland_seqslam_trimmed"


class CliResult:
    def __init__(self, code, out, err):
        self.code, self.out, self.err = code, out, err


@pytest.fixture
def run_cli(capsys):
    """Run the CLI in-process; return exit code, stdout and stderr."""

    def run(*args):
        capsys.readouterr()
        code = cli_main([str(a) for a in args])
        captured = capsys.readouterr()
        return CliResult(code, captured.out, captured.err)

    return run


def assert_bad_input(result, *words):
    """Exit 2, one line on stderr naming the problem, no traceback."""
    assert result.code == 2, (result.code, result.err)
    lines = [line for line in result.err.strip().splitlines() if line.startswith("mcaplace: error:")]
    assert len(lines) == 1, result.err
    assert "Traceback" not in result.err
    for word in words:
        assert word in lines[0], (word, lines[0])


def _converted(tmp_path_factory, season: str) -> Path:
    """A season of the bundled sample converted once per session (1 frame/s, with GPS)."""
    out = tmp_path_factory.mktemp("sample") / f"{season}.mcap"
    assert cli_main(["convert", str(SAMPLE / season), "-o", str(out), "--fps", "1", "--gps",
                     str(SAMPLE / "gps.csv"), "--name", f"nordland-{season}", "-q"]) == 0
    return out


@pytest.fixture(scope="session")
def sample_summer(tmp_path_factory) -> Path:
    return _converted(tmp_path_factory, "summer")


@pytest.fixture(scope="session")
def sample_winter(tmp_path_factory) -> Path:
    return _converted(tmp_path_factory, "winter")


@pytest.fixture(scope="session")
def sample_trained(tmp_path_factory, sample_summer, sample_winter) -> tuple[Path, Path]:
    """(model, matches) of the sample with the paper's method: summer trained at scales 10,20,40 (coarse
    grid), winter matched."""
    d = tmp_path_factory.mktemp("trained")
    model = d / "model.mcap"
    assert cli_main(["train", str(sample_summer), "-o", str(model), "--config", "paper", "--scales", "10,20,40",
                     "--grid", "coarse", "-q"]) == 0
    matches = d / "matches.mcap"
    assert cli_main(["match", str(model), str(sample_winter), "-o", str(matches), "--reference",
                     str(sample_summer), "-q"]) == 0
    return model, matches


@pytest.fixture(scope="session")
def sample_default(tmp_path_factory, sample_summer, sample_winter) -> tuple[Path, Path]:
    """(model, matches) of the sample with the default recogniser."""
    d = tmp_path_factory.mktemp("default")
    model, matches = d / "model.mcap", d / "matches.mcap"
    assert cli_main(["train", str(sample_summer), "-o", str(model), "-q"]) == 0
    assert cli_main(["match", str(model), str(sample_winter), "-o", str(matches), "--reference",
                     str(sample_summer), "-q"]) == 0
    return model, matches
