"""Bit-for-bit comparison of ``HeightField.query`` between two source trees (not a test).

    PYTHONPATH=TREE_A .venv/bin/python benchmarks/query_bits.py dump A.npz [--check]
    PYTHONPATH=TREE_B .venv/bin/python benchmarks/query_bits.py dump B.npz [--check]
    .venv/bin/python benchmarks/query_bits.py compare A.npz B.npz

``dump`` queries, on the tree that PYTHONPATH names, the issue-12 solid (bench_cad.py's
``solid74()`` written to STEP), the OCP parts of tests/test_cad_step.py (box with holes and
pocket, revolved cavity) and multi-patch JSON designs at uniform random points over their
bounds (widened by 2 mm, so some fall outside): batches of 1, 2, 7 and 300 points (three of
each) and one of 1e5; every field (z, normal, inside, patch, u, w) goes into the .npz.
``--check`` adds the results of every query that ``sim.check`` makes on the solid at 0.05 mm
(bench_cad.py's raster program), with their inputs. ``compare`` prints how many arrays differ
in any byte (exit 1 when some do); the check's queries are paired by their inputs (it issues
some from threads, in either order). Prints the CPU seconds of each part (a rough cost).
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
JSONS = ("cubic_bezier_die", "compound_crhs_die", "acrhs_die", "case_study_printed")


def _fields(q, key, out):
    for f in q._fields:
        out[f"{key}_{f}"] = np.asarray(getattr(q, f))


def dump(path: str, check: bool) -> None:
    sys.path[:0] = [str(ROOT / "benchmarks"), str(ROOT / "tests")]
    import bench_cad
    from cam.design.design_io import load_design
    from cam.design.heightfield import HeightField, make_height_field
    from cam.design.step import write_shape

    tmp = Path(tempfile.mkdtemp())
    parts = {"solid74": bench_cad.solid74}
    try:
        import test_cad_step
        parts.update(box=test_cad_step.box_part, cavity=test_cad_step.cavity_part)
    except Exception:  # noqa: BLE001 - OCP's test parts are optional
        pass
    out, cpu = {}, {}
    files = {}
    for name, make in parts.items():
        files[name] = tmp / f"{name}.step"
        write_shape(make(), files[name])
    for name in JSONS:
        files[name] = ROOT / "data" / "designs" / f"{name}.json"
    for name, f in files.items():
        d = load_design(f)
        hf = make_height_field(d)
        b = d.bounds
        rng = np.random.default_rng(7)
        c0 = time.process_time()
        for n in (1, 2, 7, 300, 100_000):
            for rep in range(3 if n < 1000 else 1):
                x = rng.uniform(b[0, 0] - 2, b[1, 0] + 2, n)
                y = rng.uniform(b[0, 1] - 2, b[1, 1] + 2, n)
                _fields(hf.query(x, y), f"{name}_{n}_{rep}", out)
        cpu[name] = time.process_time() - c0
    if check:
        import sim
        calls = []
        orig = HeightField.query

        def query(self, x, y):
            q = orig(self, x, y)
            _fields(q, f"check{len(calls)}", out)
            out[f"check{len(calls)}_x"], out[f"check{len(calls)}_y"] = np.array(x), np.array(y)
            calls.append(np.size(x))
            return q

        HeightField.query = query
        prog = tmp / "raster.ngc"
        bench_cad.raster_program(prog)
        c0 = time.process_time()
        sim.check(str(prog), load_design(files["solid74"]), "ball:d=10", resolution=0.05,
                  stock="0,0,0:280,160,40", max_gouge=0.05)
        cpu[f"check ({len(calls)} queries)"] = time.process_time() - c0
        HeightField.query = orig
    np.savez(path, **out)
    print("CPU s:", ", ".join(f"{k} {v:.2f}" for k, v in cpu.items()))


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    if sorted(a.files) != sorted(b.files):
        print(f"different keys: {sorted(set(a.files) ^ set(b.files))[:10]}")
        return 1
    # the check's queries matched by their inputs (the check issues some from threads, in
    # either order)
    def by_input(z):
        n = sum(1 for k in z.files if k.startswith("check") and k.endswith("_x"))
        return {z[f"check{i}_x"].tobytes() + z[f"check{i}_y"].tobytes(): i for i in range(n)}

    ia, ib = by_input(a), by_input(b)
    pair = {i: ib.get(key) for key, i in ia.items()}

    def other(k):
        if not k.startswith("check"):
            return k
        i, f = k[5:].split("_", 1)
        j = pair.get(int(i))
        return None if j is None else f"check{j}_{f}"

    bad = [k for k in a.files if other(k) is None or a[k].dtype != b[other(k)].dtype
           or a[k].shape != b[other(k)].shape or a[k].tobytes() != b[other(k)].tobytes()]
    print(f"{len(a.files)} arrays, {sum(a[k].size for k in a.files)} values; "
          f"differing in any byte: {len(bad)} {bad[:10]}")
    return 1 if bad else 0


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "dump":
        dump(sys.argv[2], "--check" in sys.argv[3:])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        print(__doc__)
        sys.exit(2)
