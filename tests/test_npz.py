"""sim.output.npz.savez_stored writes numpy.savez's file: the same members, byte for byte,
and numpy.load reads it back."""
import io
import zipfile

import numpy as np

from sim.output.npz import savez_stored


def _members(buf):
    with zipfile.ZipFile(io.BytesIO(buf)) as zf:
        return {i.filename: (zf.read(i.filename), i.compress_type) for i in zf.infolist()}


def test_same_members_as_numpy_savez(tmp_path):
    rng = np.random.default_rng(3)
    arrays = {"z": rng.normal(size=(37, 53)), "move": rng.integers(-1, 9, (37, 53)).astype(np.int32),
              "x0": 1.25, "y0": -3.0, "dx": 0.01, "flag": rng.random((5, 4)) > 0.5,
              "f32": rng.random(11).astype(np.float32), "empty": np.zeros((0, 3)),
              "fortran": np.asfortranarray(rng.random((6, 7))), "view": rng.random((8, 9))[:, ::2]}
    a, b = io.BytesIO(), io.BytesIO()
    np.savez(a, **arrays)
    savez_stored(b, **arrays)
    assert _members(a.getvalue()) == _members(b.getvalue())
    p = tmp_path / "h.npz"
    savez_stored(p, **arrays)
    with np.load(p) as d:
        assert sorted(d.files) == sorted(arrays)
        for k, v in arrays.items():
            got = d[k]
            assert got.dtype == np.asarray(v).dtype and np.array_equal(got, v)
