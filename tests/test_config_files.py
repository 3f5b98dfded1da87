"""The example config files in deploy/ say exactly what the code's defaults are, and a wrong file
is refused with an error that names the problem."""

from pathlib import Path

import pytest

from llmdrone.actors.drone.profile import PROFILES, FlightProfile, ProfileError
from llmdrone.schemas.pad import PadFileError, PadLayout

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"


def test_the_example_pad_file_is_the_papers_pad():
    assert PadLayout.load(DEPLOY / "pad.toml") == PadLayout()


def test_the_example_flight_file_is_the_paper_profile():
    assert FlightProfile.load(DEPLOY / "flight.toml") == PROFILES["paper"]


def test_a_pad_file_with_an_unknown_field_is_refused_by_name(tmp_path):
    path = tmp_path / "pad.toml"
    path.write_text((DEPLOY / "pad.toml").read_text() + "\ncell_mm = 19.05\n")
    with pytest.raises(PadFileError, match="cell_mm"):
        PadLayout.load(path)


def test_a_pad_file_whose_block_does_not_fit_its_cell_is_refused(tmp_path):
    path = tmp_path / "pad.toml"
    path.write_text("cell_m = 0.02\nblock_m = 0.025\n")
    with pytest.raises(PadFileError, match="does not fit a cell"):
        PadLayout.load(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("hump_base_m = 0.015\n", "leaves no wall"),
        ("hump_top_m = 0.012\n", "narrower than its base"),
        ('surface = "bumpy"\n', "surface"),
    ],
)
def test_a_pad_file_whose_humps_do_not_fit_its_blocks_is_refused(tmp_path, text, message):
    path = tmp_path / "pad.toml"
    path.write_text(text)
    with pytest.raises(PadFileError, match=message):
        PadLayout.load(path)
    path.write_text('surface = "flat"\n' + text if "surface" not in text else 'surface = "flat"\n')
    assert PadLayout.load(path).surface == "flat", "a flat pad has no humps to check"


def test_a_flight_file_with_a_wrong_type_is_refused_by_field(tmp_path):
    path = tmp_path / "flight.toml"
    path.write_text('cruise_z_m = "high"\n')
    with pytest.raises(ProfileError, match="cruise_z_m"):
        FlightProfile.load(path)
