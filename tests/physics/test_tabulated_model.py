"""The ``tabulated`` specular effect in ModelSpec and on the command line."""

import argparse

import pytest

from bayesbrdf.cli.args import add_model_arguments, model_from_args
from bayesbrdf.core.errors import BadInput
from bayesbrdf.physics.model import DIFFRACTION_EFFECTS, FRESNELS, MASKINGS, ModelSpec


def test_parameter_names():
    spec = ModelSpec.parse("lambert+tabulated+diffraction", ndf_knots=5)
    assert spec.parameter_names == (
        "kd_R", "kd_G", "kd_B", "ks", "F0_R", "F0_G", "F0_B",
        "ndf_c1", "ndf_c2", "ndf_c3", "ndf_c4", "ndf_tau", "psd_A", "psd_b", "psd_c",
    )  # fmt: skip
    assert "alpha" not in spec.parameter_names


@pytest.mark.parametrize("diffraction", DIFFRACTION_EFFECTS)
@pytest.mark.parametrize("fresnel", FRESNELS)
@pytest.mark.parametrize("masking", MASKINGS)
def test_every_combination_parses_and_round_trips(diffraction, fresnel, masking):
    spec = ModelSpec.parse(
        f"lambert+tabulated+{diffraction}", fresnel=fresnel, masking=masking, ndf_knots=6,
        ndf_prior_scale=0.5,
    )  # fmt: skip
    back = ModelSpec.from_dict(spec.to_dict())
    assert back == spec and back.ndf_knots == 6 and back.ndf_prior_scale == 0.5


def test_other_models_keep_their_records():
    assert "ndf_knots" not in ModelSpec.parse("lambert+ggx+diffraction").to_dict()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"ndf_knots": 3}, "ndf_knots .* must be an integer >= 4"),
        ({"ndf_knots": 4.5}, "ndf_knots .* must be an integer >= 4"),
        ({"ndf_prior_scale": 0.0}, "ndf_prior_scale .* must be a finite number > 0"),
        ({"ndf_prior_scale": float("inf")}, "ndf_prior_scale .* must be a finite number > 0"),
    ],
)
def test_bad_options_are_one_line(options, message):
    with pytest.raises(BadInput, match=message) as e:
        ModelSpec.parse("lambert+tabulated+diffraction", **options)
    assert "\n" not in str(e.value)


def test_cli_flags():
    parser = argparse.ArgumentParser()
    add_model_arguments(parser, default_model="lambert+tabulated+diffraction")
    args = parser.parse_args(["--ndf-knots", "8", "--ndf-prior-scale", "1.5"])
    spec = model_from_args(args)
    assert (spec.ndf_knots, spec.ndf_prior_scale) == (8, 1.5)
    with pytest.raises(BadInput, match="ndf_knots"):
        model_from_args(parser.parse_args(["--ndf-knots", "2"]))
