"""``bayesbrdf synth``: write a synthetic MERL file and its truth (DESIGN §8).

``synth --preset NAME --out F.binary`` or ``synth --params F.truth.json --out F.binary`` writes
``F.binary`` (MERL format; bins below the horizon are written negative, i.e. missing) and
``F.truth.json`` beside it: the model options, bin convention, noise, seed and parameters that
reproduce the file byte for byte (``synth --params F.truth.json`` gives the same bytes).

``--noise`` and ``--seed`` override the preset's or the truth file's values (the global
``--synthetic-noise`` / ``--synthetic-seed`` are accepted as synonyms when the former are not
given). The bin convention is the truth file's; a ``--convention`` other than the default that
contradicts it is an error. Both files are written atomically, and neither is written on bad
input.
"""

import argparse
import json
from pathlib import Path

from bayesbrdf.cli.output import emit
from bayesbrdf.core.atomic import atomic_path
from bayesbrdf.core.errors import BadInput

__all__ = ["HELP", "add_arguments", "main", "truth_path_for"]

HELP = "write a synthetic MERL .binary file (a preset or a truth file) and its F.truth.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--preset | --params``, ``--out``, ``--noise`` and ``--seed``."""
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--preset", metavar="NAME", help="a built-in synthetic preset")
    src.add_argument(
        "--params", metavar="FILE.json", help="a truth file (model options and parameters)"
    )
    parser.add_argument("--out", required=True, metavar="F.binary", help="the MERL file to write")
    parser.add_argument(
        "--noise",
        type=float,
        metavar="S",
        help="log-normal noise sigma (default: the preset's or the truth file's)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        metavar="N",
        help="seed of the noise (default: the preset's or the truth file's)",
    )


def truth_path_for(out: Path) -> Path:
    """``F.binary`` -> ``F.truth.json`` (other names get ``.truth.json`` appended)."""
    if out.suffix == ".binary":
        return out.with_suffix(".truth.json")
    return out.with_name(out.name + ".truth.json")


def _first(*values):
    return next((v for v in values if v is not None), None)


def main(args: argparse.Namespace) -> int:
    """Synthesise, then write both files atomically."""
    from bayesbrdf.io.merl import write_merl
    from bayesbrdf.io.synthetic import preset_truth, read_params_file, table_from_truth

    out = Path(args.out)
    if not out.parent.is_dir():
        raise BadInput(f"--out {out}: directory {out.parent} does not exist")
    if out.is_dir():
        raise BadInput(f"--out {out}: is a directory; give a file path such as F.binary")
    truth_path = truth_path_for(out)
    noise = _first(args.noise, getattr(args, "synthetic_noise", None))
    seed = _first(args.seed, getattr(args, "synthetic_seed", None))
    convention = getattr(args, "convention", "centre") or "centre"
    if args.preset is not None:
        truth, where = preset_truth(args.preset), f"--preset {args.preset}"
        truth["convention"] = convention
    else:
        truth, where = read_params_file(args.params), args.params
        file_convention = truth.get("convention", "centre")
        if convention != "centre" and convention != file_convention:
            raise BadInput(
                f"--convention {convention} contradicts {args.params} (convention "
                f"{file_convention!r}); drop one of them"
            )
        truth = {**truth, "convention": file_convention}
    table = table_from_truth(truth, noise=noise, seed=seed, where=where)
    full = table.provenance["truth"]
    text = json.dumps(full, indent=2) + "\n"
    with atomic_path(out) as tmp_bin, atomic_path(truth_path) as tmp_json:
        write_merl(tmp_bin, table)
        tmp_json.write_text(text)
    payload = {"out": str(out), "truth": full, "truth_path": str(truth_path)}
    lines = [f"wrote {out} and {truth_path}", f"model {full['model']}"]
    lines += [f"  {k} = {v:g}" for k, v in full["parameters"].items()]
    lines.append(f"noise {full['noise']:g}, seed {full['seed']}, convention {full['convention']}")
    emit(args, payload, "\n".join(lines))
    return 0
