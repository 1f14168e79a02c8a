"""Sessions as .nde files: the NDT industry's open file format (NDE 4.3, HDF5 + JSON).

``write_nde(path, poses, config, grid)`` writes a whole session,
:class:`NdeWriter` writes one as it goes (``live=True``: SWMR, flushed every
second by :class:`LiveNdeWriter`), ``read_nde(path)`` reads one back.  The
layout (paths, encoder resolutions, the Setup) is in :mod:`.layout`, the frames
and signs in ``docs/nde.md``.  Needs the ``nde`` extra (h5py, fastjsonschema).
"""

from .file import NOMINAL_WALL_MM, NdeWriter, write_nde
from .grid import GridSnapshot
from .read import NdeSession, open_nde, read_nde
from .validate import NdeError, Validators, load_validators, schema_dir

__all__ = [
    "GridSnapshot",
    "NOMINAL_WALL_MM",
    "NdeError",
    "NdeSession",
    "NdeWriter",
    "Validators",
    "load_validators",
    "open_nde",
    "read_nde",
    "schema_dir",
    "write_nde",
]
