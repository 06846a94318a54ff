"""``.npz`` writing for the large maps: :func:`numpy.savez`'s file (ZIP_STORED members
``NAME.npy``, zip64 forced as NumPy does), each contiguous array's data handed to the zip
member in one write instead of NumPy's 16 MiB copies: the CRC and the file write of a
180 MB map then run with the GIL released (the height map is written by a thread beside the
analysis)."""
from __future__ import annotations

import zipfile

import numpy as np


def savez_stored(file, **arrays) -> None:
    """Write ``arrays`` (name -> array or scalar) to ``file`` (a path or a binary file object)
    as :func:`numpy.savez` does: members ``NAME.npy`` with the same bytes."""
    fmt = np.lib.format
    with zipfile.ZipFile(file, mode="w", compression=zipfile.ZIP_STORED,
                         allowZip64=True) as zf:
        for name, val in arrays.items():
            val = np.asanyarray(val)
            with zf.open(name + ".npy", "w", force_zip64=True) as fid:
                if (val.dtype.hasobject or not val.flags.c_contiguous or val.ndim == 0
                        or type(val) is not np.ndarray):
                    fmt.write_array(fid, val)        # NumPy's own path for the small ones
                    continue
                fmt.write_array_header_1_0(fid, fmt.header_data_from_array_1_0(val))
                fid.write(memoryview(val.reshape(-1)).cast("B"))
