"""``bayesbrdf dettest``: exit codes, JSON keys, --map and --plot files, bad input (in-process)."""

import json
from pathlib import Path

import numpy as np
import pytest

from bayesbrdf.cli import main
from bayesbrdf.core.table import BRDFTable
from bayesbrdf.dettest.derivatives import MAP_ARRAYS
from bayesbrdf.io.merl import write_merl
from bayesbrdf.physics.geometry import bin_angles, both_above_horizon

DESIGN_KEYS = {"threshold", "channels", "diffraction_fraction", "discriminable_fraction"}
DESIGN_KEYS |= {"mean_prior", "channel_agreement", "n_diffraction_cells"}
CHANNEL_KEYS = {"diffraction_fraction", "discriminable_fraction", "n_valid"}


def run_cli(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def listing(d: Path):
    return sorted(p.name for p in d.iterdir())


@pytest.fixture(scope="module")
def merl_files(tmp_path_factory):
    """Two small MERL files: a smooth lobe with noise, and one whose blue channel is empty."""
    d = tmp_path_factory.mktemp("merl")
    th, td, pd = bin_angles()
    th3, td3 = th[:, None, None], td[None, :, None]
    above = both_above_horizon(th3, td3, pd[None, None, :])
    lobe = 0.05 + 2.0 * np.exp(-(np.tan(th3) ** 2) / 0.02) * (1.0 + 0.3 * np.cos(td3))
    x = 2.0 * np.sin(th3) * np.cos(td3)
    rho = lobe + 0.5 * (1.0 + (3.0 * x) ** 2) ** -1.5
    rho = np.broadcast_to(rho[..., None], (90, 90, 180, 3))
    rng = np.random.default_rng(1)
    rho = rho * np.exp(0.01 * rng.standard_normal(rho.shape))
    mask = np.broadcast_to(above[..., None], rho.shape).copy()
    good = d / "good.binary"
    write_merl(good, BRDFTable(values=np.where(mask, rho, 0.0), mask=mask))
    mask_b = mask.copy()
    mask_b[..., 2] = False
    no_blue = d / "noblue.binary"
    write_merl(no_blue, BRDFTable(values=np.where(mask_b, rho, 0.0), mask=mask_b))
    return good, no_blue


def test_one_source_json(merl_files, capsys):
    good, _ = merl_files
    code, out, err = run_cli(["dettest", str(good), "--json"], capsys)
    assert code == 0, err
    j = json.loads(out)
    assert DESIGN_KEYS <= set(j)
    assert set(j["channels"]) == {"R", "G", "B"}
    for v in j["channels"].values():
        assert CHANNEL_KEYS <= set(v) and v["n_valid"] > 1000
    assert j["threshold"] == 0.01 and j["prior"] == "ratio"
    assert 0.0 <= j["diffraction_fraction"] <= 1.0


def test_text_output_and_threshold_prior(merl_files, capsys):
    good, _ = merl_files
    code, out, err = run_cli(
        ["dettest", str(good), "--prior", "threshold", "--threshold", "0.05"], capsys
    )
    assert code == 0, err
    assert "threshold 0.05" in out and "prior threshold" in out and "auto" in out


def test_map_and_plot(merl_files, tmp_path, capsys):
    good, _ = merl_files
    out_map, out_png = tmp_path / "m.npz", tmp_path / "fig.png"
    code, out, err = run_cli(
        ["dettest", str(good), "--map", str(out_map), "--plot", str(out_png), "--json"], capsys
    )
    assert code == 0, err
    assert listing(tmp_path) == ["fig.png", "m.npz"]
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with np.load(out_map) as z:
        assert sorted(z.files) == sorted(MAP_ARRAYS)
        assert z["theta_h"].shape == z["theta_d"].shape == (90,)
        assert z["delta"].shape == (90, 90)
        for name in ("N", "sigma_N", "prior", "N_S", "valid"):
            assert z[name].shape == (90, 90, 3)
        assert all(np.isfinite(z[k]).all() for k in z.files)


def test_several_sources_give_a_list_and_one_sheet(merl_files, tmp_path, capsys):
    good, _ = merl_files
    png = tmp_path / "sheet.png"
    code, out, err = run_cli(
        ["dettest", str(good), str(good), "--json", "--plot", str(png)], capsys
    )
    assert code == 0, err
    j = json.loads(out)
    assert isinstance(j, list) and len(j) == 2 and all(DESIGN_KEYS <= set(x) for x in j)
    assert listing(tmp_path) == ["sheet.png"]


@pytest.mark.parametrize(
    ("extra", "phrase"),
    [
        (["{good}", "--map", "{tmp}/m.npz"], "one source"),
        (["--threshold", "0"], "threshold"),
        (["--min-discriminability", "2"], "min_discriminability"),
        (["--prior", "hard"], "invalid choice"),
        (["--map", "{tmp}/missing/m.npz"], "does not exist"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(merl_files, tmp_path, capsys, extra, phrase):
    good, _ = merl_files
    # Sources first (argparse does not interleave positionals with options).
    extra = [a.format(tmp=tmp_path, good=good) for a in extra]
    sources = [a for a in extra if a == str(good)]
    options = [a for a in extra if a != str(good)]
    argv = ["dettest", str(good), *sources, "--plot", str(tmp_path / "p.png"), *options]
    code, out, err = run_cli(argv, capsys)
    assert code == 2
    assert err.startswith("bayesbrdf: error:") and phrase in err and err.count("\n") == 1
    assert listing(tmp_path) == []


def test_empty_channel_and_missing_file_exit_2(merl_files, tmp_path, capsys):
    good, no_blue = merl_files
    out_map = tmp_path / "m.npz"
    code, _, err = run_cli(["dettest", str(no_blue), "--map", str(out_map)], capsys)
    assert code == 2 and "channel B" in err
    code, _, err = run_cli(["dettest", str(good), str(tmp_path / "nope.binary")], capsys)
    assert code == 2
    assert listing(tmp_path) == []
