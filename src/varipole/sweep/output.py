"""Writing a sweep: chunk files as they finish (atomically), then the results folder.

While a sweep runs, each finished chunk is written to
``.NAME.sweep-partial/chunk-NNNNNN.parquet`` beside the output folder NAME
(a temporary file renamed into place: a chunk file is whole or absent), with
``state.json`` naming the sweep's digest and chunk size. ``--resume`` reads
the chunks already there and runs only the others. When every chunk is done
the results folder is written whole through :class:`varipole._outdir.OutputFolder`
(``results.parquet``, ``results.csv``, ``sweep.toml``, the base scenario
file if there is one, ``versions.json``, ``summary.json``, ``figures/``) and
the partial folder is removed.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .._errors import MissingDependency, OutputError

__all__ = ["Partial", "write_results", "versions", "read_results"]

STATE = "state.json"


def _pyarrow():
    try:
        import pyarrow
        import pyarrow.csv  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise MissingDependency("`varipole sweep`", "pyarrow", "sweep") from None
    return pyarrow


def table(columns: Mapping[str, np.ndarray]):
    """A pyarrow table of the columns (object columns of text as strings)."""
    pa = _pyarrow()
    arrays = {}
    for k, v in columns.items():
        if v.dtype == object and k != "trajectory":
            arrays[k] = pa.array([None if x is None else str(x) for x in v], type=pa.string())
        else:
            arrays[k] = pa.array(v.tolist() if v.dtype == object else v)
    return pa.table(arrays)


class Partial:
    """The chunk files of a sweep in progress, beside its output folder."""

    def __init__(self, out: Path, digest: str, chunk_size: int, count: int) -> None:
        self.path = out.with_name(f".{out.name}.sweep-partial")
        self.state = {"written_by": "varipole sweep", "digest": digest, "chunk_size": chunk_size, "count": count}

    def _read_state(self) -> dict | None:
        try:
            return json.loads((self.path / STATE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def done(self) -> set[int]:
        """Chunks already written."""
        if not self.path.is_dir():
            return set()
        return {int(p.name[6:12]) for p in self.path.glob("chunk-??????.parquet")}

    def open(self, *, resume: bool, restart: bool) -> set[int]:
        """Prepare the folder; the chunks to skip. Refuses what it did not write, or another sweep's chunks."""
        if os.path.lexists(self.path):
            state = self._read_state()
            if state is None or state.get("written_by") != "varipole sweep" or os.path.islink(self.path):
                raise OutputError("--out", f"{str(self.path)!r} exists and was not written by varipole sweep; "
                                  "move it away.")  # fmt: skip
            finished = self.done()
            if restart or not finished:  # nothing finished: nothing to keep
                shutil.rmtree(self.path)
            elif not resume:
                raise OutputError("--out", f"an interrupted run of a sweep left {len(finished)} finished chunks in "
                                  f"{str(self.path)!r}: add --resume to continue it, or --overwrite to start again.")
            elif {k: state.get(k) for k in ("digest", "chunk_size", "count")} != {
                    k: self.state[k] for k in ("digest", "chunk_size", "count")}:  # fmt: skip
                raise OutputError("--resume", f"the chunks in {str(self.path)!r} belong to another sweep file or "
                                  f"chunk size (theirs: {state.get('chunk_size')} runs a chunk); run it with "
                                  "--overwrite to start again.")  # fmt: skip
            else:
                return finished
        self.path.mkdir()
        tmp = self.path / (STATE + ".tmp")
        tmp.write_text(json.dumps(self.state) + "\n", encoding="utf-8")
        os.replace(tmp, self.path / STATE)
        return set()

    def write(self, index: int, columns: Mapping[str, np.ndarray]) -> None:
        """Write one finished chunk atomically."""
        pq = _pyarrow().parquet
        name = self.path / f"chunk-{index:06d}.parquet"
        tmp = name.with_name(name.name + f".{os.getpid()}.tmp")
        pq.write_table(table(columns), tmp)
        os.replace(tmp, name)

    def read(self, n_chunks: int):
        """Every chunk, in run order, as one pyarrow table."""
        pa = _pyarrow()
        return pa.concat_tables([pa.parquet.read_table(self.path / f"chunk-{i:06d}.parquet") for i in range(n_chunks)],
                                promote_options="default")  # fmt: skip

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)


def versions(backend: str) -> dict[str, Any]:
    """The software that ran the sweep."""
    from .. import __version__
    from ..export import loaded_versions

    out: dict[str, Any] = {"varipole": __version__, "python": platform.python_version(),
                           "platform": platform.platform(), "backend": backend}  # fmt: skip
    out.update(loaded_versions(("numpy", "scipy", "numba", "pyarrow", "dask", "distributed")))
    return out


def write_results(folder: Path, results, sweep, summary: Mapping[str, Any], run_info: Mapping[str, Any]) -> None:
    """Fill a new results folder: results, the sweep file, the base scenario file, versions, summary."""
    pa = _pyarrow()
    pa.parquet.write_table(results, folder / "results.parquet")
    flat = results.drop_columns([c for c in results.column_names if c == "trajectory"])
    pa.csv.write_csv(flat, folder / "results.csv")
    (folder / "sweep.toml").write_text(sweep.text, encoding="utf-8")
    if sweep.base_path is not None:
        shutil.copyfile(sweep.base_path, folder / f"base-{sweep.base_path.name}")
    (folder / "versions.json").write_text(json.dumps(dict(run_info), indent=1) + "\n", encoding="utf-8")
    (folder / "summary.json").write_text(json.dumps(dict(summary), indent=1) + "\n", encoding="utf-8")


def read_results(folder: str | os.PathLike[str]):
    """A sweep's ``results.parquet`` as a pyarrow table."""
    return _pyarrow().parquet.read_table(Path(folder) / "results.parquet")
