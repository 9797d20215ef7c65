"""Execute the notebooks: ``.venv/bin/python scripts/run_notebooks.py [--quick] [NAME ...]``.

The notebooks are committed without outputs; they draw their figures when they run (the plot
functions return figures, nothing is written to disk). This script executes every notebook of
``notebooks/`` (or those named) and writes the executed copies, with their outputs, to
``--out DIR`` if given; the committed notebooks are never rewritten. ``--quick`` sets
``BAYESBRDF_QUICK=1`` (quick fits, fewer materials: what the test suite runs). ``--clear``
executes nothing: it strips the outputs and execution counts of the committed notebooks in
place (run it before committing a notebook you ran in Jupyter).

The kernel is the interpreter that runs this script (e.g. ``.venv/bin/python``): a kernel spec
``bayesbrdf-venv`` with ``argv = [sys.executable, "-m", "ipykernel_launcher", ...]`` is written to
a temporary folder and handed to nbclient through a ``KernelManager``, so neither a registered
Jupyter kernel nor ``jupyter kernelspec install`` is needed (a fresh clone works as it is), and a
user's own ``python3`` kernel cannot be picked by mistake. ``BAYESBRDF_DATA`` defaults to
``../shared/data`` as in the Makefile. Exit status 1 if any notebook failed.
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
KERNEL_NAME = "bayesbrdf-venv"

__all__ = [
    "clear_outputs",
    "execute_notebook",
    "has_outputs",
    "kernel_manager",
    "main",
    "notebook_paths",
]


def notebook_paths(names=None) -> list[Path]:
    """The notebooks to run: all of ``notebooks/*.ipynb`` or those named (stem or file)."""
    paths = sorted(NOTEBOOKS.glob("[0-9]*.ipynb"))
    if not names:
        return paths
    chosen = []
    for name in names:
        hits = [p for p in paths if name in (p.name, p.stem) or p.stem.startswith(name)]
        if len(hits) != 1:
            raise SystemExit(f"run_notebooks: no single notebook matches {name!r}")
        chosen.append(hits[0])
    return chosen


def kernel_manager(spec_dir: Path):
    """A KernelManager whose kernel is this interpreter (see the module docstring)."""
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    d = spec_dir / KERNEL_NAME
    d.mkdir(parents=True, exist_ok=True)
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": f"Python ({sys.executable})",
        "language": "python",
    }
    (d / "kernel.json").write_text(json.dumps(spec))
    ksm = KernelSpecManager(kernel_dirs=[str(spec_dir)], ensure_native_kernel=False)
    return KernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=ksm)


def has_outputs(nb) -> bool:
    """Whether any code cell of ``nb`` holds outputs or an execution count."""
    return any(
        c.get("outputs") or c.get("execution_count") is not None
        for c in nb.cells
        if c.cell_type == "code"
    )


def clear_outputs(nb):
    """Strip every code cell's outputs and execution count (in place); return ``nb``."""
    for c in nb.cells:
        if c.cell_type == "code":
            c.outputs = []
            c.execution_count = None
    return nb


def execute_notebook(path: Path, *, quick: bool, timeout: int = 3600):
    """Execute one notebook in its folder; return the executed ``NotebookNode``.

    Raises
    ------
    nbclient.exceptions.CellExecutionError
        When a cell fails (the message names the cell and the error).
    """
    import nbformat
    from nbclient import NotebookClient

    env = {
        "BAYESBRDF_QUICK": "1" if quick else "0",
        "BAYESBRDF_DATA": os.environ.get("BAYESBRDF_DATA") or str(ROOT.parent / "shared" / "data"),
    }
    old = {k: os.environ.get(k) for k in (*env, "MPLBACKEND")}
    os.environ.update(env)
    os.environ["MPLBACKEND"] = "Agg"
    try:
        nb = nbformat.read(path, as_version=4)
        with tempfile.TemporaryDirectory(prefix="bayesbrdf-kernel-") as spec_dir:
            client = NotebookClient(
                nb,
                km=kernel_manager(Path(spec_dir)),
                timeout=timeout,
                resources={"metadata": {"path": str(path.parent)}},
            )
            # We own the kernel manager, so ask nbclient to shut the kernel down and close its
            # channels (it leaves a manager it was given running by default: unclosed sockets).
            client.execute(cleanup_kc=True)
        return nb
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _write(nb, path: Path) -> None:
    import nbformat

    tmp = path.with_name(f".{path.name}.tmp")
    nbformat.write(nb, tmp)
    os.replace(tmp, path)


def main(argv=None) -> int:
    """Run the notebooks; print one line per notebook."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebooks to run (default: all)")
    parser.add_argument("--quick", action="store_true", help="BAYESBRDF_QUICK=1 (short mode)")
    parser.add_argument("--out", type=Path, help="write the executed notebooks here")
    parser.add_argument("--clear", action="store_true", help="strip the committed outputs only")
    parser.add_argument("--timeout", type=int, default=3600, help="seconds per cell")
    args = parser.parse_args(argv)

    paths = notebook_paths(args.names)
    if args.clear:
        import nbformat

        for path in paths:
            nb = nbformat.read(path, as_version=4)
            if has_outputs(nb):
                _write(clear_outputs(nb), path)
                print(f"cleared {path.name}", flush=True)
        return 0
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
    failed = 0
    for path in paths:
        t0 = time.perf_counter()
        try:
            nb = execute_notebook(path, quick=args.quick, timeout=args.timeout)
        except Exception as e:  # report and go on with the next notebook
            failed += 1
            first = str(e).strip().splitlines()
            print(
                f"FAILED {path.name} after {time.perf_counter() - t0:.0f} s: "
                f"{type(e).__name__}: {first[-1] if first else ''}",
                flush=True,
            )
            continue
        if args.out:
            _write(nb, args.out / path.name)
        print(f"ok {path.name} in {time.perf_counter() - t0:.0f} s", flush=True)
    if args.out:
        print(f"executed notebooks in {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
