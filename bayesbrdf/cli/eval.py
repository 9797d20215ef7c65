"""``bayesbrdf eval``: model values at given directions (DESIGN §8).

``eval --run RUN.nc --directions D.csv [--draws N [--no-noise]] [--out F.csv]`` evaluates a
fitted run instead: ``R, G, B`` are its model at the posterior mean of every parameter; with
``--draws N`` the columns ``R_mean, G_mean, B_mean, R_sd, G_sd, B_sd`` follow, the posterior
predictive mean and sd of ρ over N draws evenly spaced over the pooled draws, including the
fitted log-space noise floor σ0 (``log(ρ + ε) ~ Normal(log(ρ_s + ε), σ0_s²)``, exact
log-normal moments; normal likelihood only) unless ``--no-noise`` (the model's own spread
over the draws). See :func:`bayesbrdf.api.run_prediction`. ``--run`` takes no ``--params``
and no model option: the run fixes both.

``eval --model M --params P.json --directions D.csv [--out F.csv]`` reads a CSV with the
columns ``theta_i, phi_i, theta_o, phi_o`` (radians, any order, nothing else) and writes the
same rows plus ``R, G, B`` (BRDF in 1/sr, 0 where a direction is at or below the horizon), to
F.csv (atomically) or stdout; ``--json`` prints ``{"rows": [...]}``.

``P.json`` is a truth file (as written by ``synth``) or ``{"parameters": {...}}``, optionally
with model options. How options combine: each model option (model, fresnel, masking,
channel amplitudes, spectral mode, wavelengths, metal, free ks, free wavelengths) is taken from
the command line or from the file; if both give it and the values differ, that is an error
(naming the option); if neither does, the default applies. ``--model`` is required unless the
file has ``model``. The file's ``noise``, ``seed``, ``convention`` and ``preset`` are ignored.
"""

import argparse
import csv
import io
import math
import sys
from pathlib import Path

import numpy as np

from bayesbrdf.cli.args import parse_wavelengths
from bayesbrdf.cli.output import emit
from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput
from bayesbrdf.physics.model import CHANNEL_AMPLITUDES, FRESNELS, MASKINGS, METALS

__all__ = ["DIRECTION_COLUMNS", "HELP", "add_arguments", "read_directions", "main"]

HELP = (
    "evaluate a model with given parameters, or a fitted run (--run), at (theta_i, phi_i, "
    "theta_o, phi_o) directions"
)

DIRECTION_COLUMNS = ("theta_i", "phi_i", "theta_o", "phi_o")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--model``, ``--params``, ``--directions``, ``--out`` and the model options.

    The model options have no argparse defaults (a value given in P.json must not look like a
    conflict); the help shows :class:`~bayesbrdf.physics.model.ModelSpec`'s defaults.
    """
    from bayesbrdf.cli.args import effects_help, spec_default, wavelengths_help

    def default(name: str) -> str:
        return f" (default {spec_default(name)})"

    parser.add_argument(
        "--model", metavar="M", help=effects_help() + " (default: the 'model' of P.json)"
    )
    parser.add_argument(
        "--params", metavar="P.json", help="parameters file (required unless --run)"
    )
    parser.add_argument(
        "--run",
        metavar="RUN.nc",
        help="a fitted run (bayesbrdf fit --out): evaluate its posterior-mean model",
    )
    parser.add_argument(
        "--draws",
        type=int,
        metavar="N",
        help="with --run: also the posterior predictive mean and sd over N draws evenly "
        "spaced over the pooled draws (columns R_mean..B_sd), with the noise floor sigma0",
    )
    parser.add_argument(
        "--no-noise",
        action="store_true",
        help="with --draws: the model's own mean and sd over the draws, without sigma0",
    )
    parser.add_argument(
        "--directions", required=True, metavar="D.csv", help="CSV: " + ", ".join(DIRECTION_COLUMNS)
    )
    parser.add_argument("--out", metavar="F.csv", help="write the CSV here instead of stdout")
    parser.add_argument("--fresnel", choices=FRESNELS, help="Fresnel form" + default("fresnel"))
    parser.add_argument(
        "--masking", choices=MASKINGS, help="Smith masking form" + default("masking")
    )
    parser.add_argument(
        "--channel-amplitudes",
        choices=CHANNEL_AMPLITUDES,
        help="one PSD amplitude or one per channel" + default("channel_amplitudes"),
    )
    parser.add_argument(
        "--spectral", metavar="MODE", help="effective or bands:N" + default("spectral")
    )
    parser.add_argument("--wavelengths", metavar="R,G,B|PRESET", help=wavelengths_help())
    parser.add_argument("--metal", choices=METALS, help="fix n, k of a conductor from tables")
    parser.add_argument(
        "--free-ks",
        action="store_const",
        const=True,
        default=None,
        help="ks is a parameter with a conductor Fresnel (default: fixed to 1)",
    )
    parser.add_argument(
        "--free-wavelengths",
        action="store_const",
        const=True,
        default=None,
        help="the wavelength ratios lambda_R/G, lambda_B/G are parameters (default: fixed)",
    )


def _merge_options(args: argparse.Namespace, doc: dict, where: str) -> dict:
    """Model options from the command line and the params file; conflicts are errors."""
    cli = {
        "model": args.model,
        "fresnel": args.fresnel,
        "masking": args.masking,
        "channel_amplitudes": args.channel_amplitudes,
        "spectral": args.spectral,
        "wavelengths": None if args.wavelengths is None else parse_wavelengths(args.wavelengths),
        "metal": args.metal,
        "free_ks": args.free_ks,
        "free_wavelengths": args.free_wavelengths,
    }
    merged = {}
    for key, value in cli.items():
        in_file = doc.get(key)
        if value is not None and in_file is not None and _differs(value, in_file):
            flag = "--" + key.replace("_", "-")
            raise BadInput(
                f"{flag} {_show(value)} conflicts with {key} {_show(in_file)} in {where}; "
                "give it in one place only"
            )
        chosen = value if value is not None else in_file
        if chosen is not None:
            merged[key] = chosen
    if "model" not in merged:
        raise BadInput(f"no model: give --model M or a 'model' key in {where}")
    return merged


def _differs(a, b) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) != len(b) or any(float(x) != float(y) for x, y in zip(a, b, strict=False))
    return a != b


def _show(v) -> str:
    return ",".join(str(x) for x in v) if isinstance(v, list | tuple) else repr(v)


def read_directions(path: str | Path) -> tuple[list[str], np.ndarray]:
    """The columns (in file order) and an (n, 4) array of theta_i, phi_i, theta_o, phi_o.

    Raises
    ------
    BadInput
        For a missing file, wrong or duplicate columns, no rows, a short row or a value that
        is not a finite number (naming the line).
    """
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"--directions {path}: no such file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise BadInput(f"--directions {path}: cannot read: {e}") from None
    reader = csv.reader(io.StringIO(text))
    header = [h.strip() for h in next(reader, [])]
    if sorted(header) != sorted(DIRECTION_COLUMNS):
        raise BadInput(
            f"--directions {path}: columns {header} must be exactly "
            f"{', '.join(DIRECTION_COLUMNS)} (radians, any order)"
        )
    order = [header.index(c) for c in DIRECTION_COLUMNS]
    rows = []
    for line, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise BadInput(
                f"--directions {path}, line {line}: {len(row)} values, expected {len(header)}"
            )
        try:
            values = [float(row[i]) for i in order]
        except ValueError:
            raise BadInput(f"--directions {path}, line {line}: not a number in {row}") from None
        if not all(math.isfinite(v) for v in values):
            raise BadInput(f"--directions {path}, line {line}: non-finite value in {row}")
        rows.append(values)
    if not rows:
        raise BadInput(f"--directions {path}: no rows after the header")
    return header, np.array(rows, dtype=float)


def _unit(theta, phi) -> np.ndarray:
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)


_MODEL_FLAGS = (
    "model",
    "fresnel",
    "masking",
    "channel_amplitudes",
    "spectral",
    "wavelengths",
    "metal",
    "free_ks",
    "free_wavelengths",
)


def _check_run_flags(args: argparse.Namespace) -> None:
    """--run excludes --params and the model options; --draws and --no-noise need --run."""
    if args.run is None:
        if args.params is None:
            raise BadInput("give --params P.json (with --model) or --run RUN.nc")
        for flag, value in (("--draws", args.draws), ("--no-noise", args.no_noise or None)):
            if value is not None:
                raise BadInput(f"{flag} needs --run RUN.nc: a parameters file has no posterior")
        return
    given = [f for f in _MODEL_FLAGS if getattr(args, f) is not None]
    if args.params is not None:
        given.insert(0, "params")
    if given:
        flag = "--" + given[0].replace("_", "-")
        raise BadInput(f"--run fixes the model and its parameters: drop {flag}")
    if args.no_noise and args.draws is None:
        raise BadInput("--no-noise needs --draws N")
    if args.draws is not None and args.draws < 1:
        raise BadInput(f"--draws must be >= 1, got {args.draws}")


def _evaluate_run(args: argparse.Namespace, wi: np.ndarray, wo: np.ndarray):
    """``(columns, values (n, k), model name)`` of ``--run``: R, G, B and the draws' moments."""
    from bayesbrdf.api import read_run, run_prediction
    from bayesbrdf.physics.lobes import evaluate_directions

    tree = read_run(args.run).tree
    try:
        pred = run_prediction(
            tree,
            lambda spec, p: evaluate_directions(spec, p, wi, wo),
            draws=args.draws,
            noise=not args.no_noise,
        )
    except BadInput as e:
        raise BadInput(f"--run {args.run}: {e}") from None
    columns, parts = ["R", "G", "B"], [pred.model]
    if pred.mean is not None and pred.sd is not None:
        columns += ["R_mean", "G_mean", "B_mean", "R_sd", "G_sd", "B_sd"]
        parts += [pred.mean, pred.sd]
    return columns, np.column_stack(parts), pred.spec.name, pred


def main(args: argparse.Namespace) -> int:
    """Evaluate and print or write the rows."""
    from bayesbrdf.io.synthetic import check_parameter_values, read_params_file, spec_from_truth
    from bayesbrdf.physics.lobes import evaluate_directions

    _check_run_flags(args)
    if args.run is None:
        doc = read_params_file(args.params)
        spec = spec_from_truth(_merge_options(args, doc, args.params), where=args.params)
        params = check_parameter_values(doc["parameters"], args.params)
        spec.check_parameters(params, where=args.params)
    header, d = read_directions(args.directions)
    out = Path(args.out) if args.out else None
    if out is not None and not out.parent.is_dir():
        raise BadInput(f"--out {out}: directory {out.parent} does not exist")
    wi, wo = _unit(d[:, 0], d[:, 1]), _unit(d[:, 2], d[:, 3])
    extra: dict = {}
    if args.run is None:
        value_columns, values = ["R", "G", "B"], evaluate_directions(spec, params, wi, wo)
        model_name = spec.name
    else:
        value_columns, values, model_name, pred = _evaluate_run(args, wi, wo)
        extra = {"run": str(args.run), "n_draws": pred.n_draws}
        if pred.n_draws:
            extra["noise"] = "sigma0" if pred.noise else "none"
    by_name = dict(zip(DIRECTION_COLUMNS, d.T, strict=True))
    columns = [*header, *value_columns]
    table = np.column_stack([*(by_name[c] for c in header), values])
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([[repr(float(v)) for v in row] for row in table])
    if out is not None:
        with atomic_path(out) as tmp:
            tmp.write_text(buf.getvalue())
    if getattr(args, "json", False):
        rows = [dict(zip(columns, map(float, row), strict=True)) for row in table]
        payload = {"rows": rows, "model": model_name, **extra}
        if out is not None:
            payload["out"] = str(out)
        emit(args, payload, "")
    elif out is None:
        sys.stdout.write(buf.getvalue())
    else:
        print(f"wrote {len(table)} rows to {out}")
    return 0
