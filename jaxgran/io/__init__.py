"""Reading and writing packings.

* :func:`read_csv` / :func:`write_csv`: particle (and contact) tables;
* :func:`save_packing` / :func:`load_packing`: a whole :class:`~jaxgran.Packing`, exactly,
  as ``.npz`` or ``.json``;
* :func:`read_lammps_dump`: LAMMPS/LIGGGHTS text dumps (streamed, one frame chosen);
* :func:`read_yade_text`: YADE ``x y z r`` exports;
* :func:`write_vtk`: particles, contact network and a solved state (u, omega, contact
  forces and couples, particle stress) for ParaView (optional ``meshio``);
  :func:`write_vtk_series`: a load path as ``.vtu`` steps and a ``.pvd`` collection;
* :func:`atomic_write`, :func:`atomic_open`, :func:`atomic_path`: the atomic writes every
  writer uses (temporary file in the same folder, then ``os.replace``; existing files are
  replaced only with ``overwrite=True``, else :class:`~jaxgran.errors.OutputExistsError`).

Units are taken as given: jaxgran never converts lengths, forces or volumes; a packing read
from a file is in the file's units, and a file written holds the packing's.

Every reader reports a malformed input as :class:`~jaxgran.errors.ParseError` naming the
file and, where it applies, the line: a row with the wrong number of fields, a field that
is not a number, NaN or infinity, a radius <= 0, two particles at the same position, a
contact naming a missing particle, a truncated or crafted file.
"""

from ..errors import FormatError, MissingDependencyError
from .atomic import atomic_open, atomic_path, atomic_write
from .csvfiles import read_csv, write_csv
from .dem import read_lammps_dump, read_yade_text
from .native import load_packing, save_packing
from .vtk import particle_stress, write_vtk, write_vtk_series


def load_any(path, **kwargs):
    """Read a packing, choosing the reader by the file's suffix: ``.npz``/``.json``
    (:func:`load_packing`), ``.csv`` (:func:`read_csv`), ``.dump``/``.lammpstrj``/``.lmp``
    (:func:`read_lammps_dump`, last frame), ``.txt``/``.yade`` (:func:`read_yade_text`).
    Keyword arguments go to that reader."""
    from pathlib import Path

    from ..errors import FormatError as _FormatError

    suffix = Path(path).suffix.lower()
    if suffix in (".npz", ".json"):
        return load_packing(path, **kwargs)
    if suffix == ".csv":
        return read_csv(path, **kwargs)
    if suffix in (".dump", ".lammpstrj", ".lmp") or Path(path).name.startswith("dump."):
        return read_lammps_dump(path, **kwargs)
    if suffix in (".txt", ".yade", ".dat"):
        return read_yade_text(path, **kwargs)
    raise _FormatError(
        f"{path}: unknown packing format {suffix!r}; use .npz, .json, .csv, a LAMMPS dump "
        "(.dump, .lammpstrj) or YADE text (.txt)"
    )


__all__ = [
    "load_any",
    "FormatError",
    "MissingDependencyError",
    "atomic_open",
    "atomic_path",
    "atomic_write",
    "load_packing",
    "read_csv",
    "read_lammps_dump",
    "read_yade_text",
    "save_packing",
    "write_csv",
    "particle_stress",
    "write_vtk",
    "write_vtk_series",
]
