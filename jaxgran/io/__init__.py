"""Reading and writing packings.

* :func:`read_csv` / :func:`write_csv`: particle (and contact) tables;
* :func:`save_packing` / :func:`load_packing`: a whole :class:`~jaxgran.Packing`, exactly,
  as ``.npz`` or ``.json``;
* DEM codes' files, recognised by their content (:func:`detect_format`, :func:`load_any`):
  :func:`read_lammps_dump` (LAMMPS/LIGGGHTS dumps, streamed, one frame chosen),
  :func:`read_lammps_data` (``write_data``), :func:`read_lammps_contacts` (local dumps of
  ``compute pair/gran/local``/``property/local``), :func:`read_yade_text` (``export.text``,
  ``textExt``, ``SpherePack.save``), :func:`read_yade_vtk`, :func:`read_yade_contacts`,
  :func:`read_mercury_data` and :func:`read_mercury_fstat`; :func:`read_dem` reads a
  :class:`DEMState` (packing, free or periodic, with the file's contacts, forces and
  stiffnesses; :meth:`DEMState.equilibrium_residuals`, :meth:`DEMState.law_from_file`);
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
from .dem import (
    contact_table,
    load_any,
    particle_frame,
    read_lammps_contacts,
    read_lammps_data,
    read_lammps_dump,
    read_mercury_data,
    read_mercury_fstat,
    read_yade_contacts,
    read_yade_text,
    read_yade_vtk,
)
from .demstate import DEMState, EquilibriumResiduals, read_dem
from .detect import detect_format
from .lammps import liggghts_columns
from .native import load_packing, save_packing
from .vtk import particle_stress, write_vtk, write_vtk_series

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
    "DEMState",
    "EquilibriumResiduals",
    "contact_table",
    "detect_format",
    "liggghts_columns",
    "particle_frame",
    "read_dem",
    "read_lammps_contacts",
    "read_lammps_data",
    "read_mercury_data",
    "read_mercury_fstat",
    "read_yade_contacts",
    "read_yade_vtk",
    "save_packing",
    "write_csv",
    "particle_stress",
    "write_vtk",
    "write_vtk_series",
]
