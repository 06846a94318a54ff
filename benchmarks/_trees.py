"""A committed tree of this repository unpacked beside the working one, for side-by-side runs."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def export_tree(rev: str, dest: Path) -> Path:
    """``git archive REV`` of this repository unpacked into ``dest`` (created); returns it."""
    dest.mkdir(parents=True, exist_ok=True)
    arch = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True,
                          capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=arch, check=True)
    compile_tree(dest)
    return dest


def compile_tree(tree: Path) -> None:
    """The bytecode of a tree's package directories, as an installed package has it: with
    ``PYTHONDONTWRITEBYTECODE`` set (CI, this project's machines) a tree without it compiles
    its ~80 modules again in every process (about 0.2-0.5 s), a cost the other tree of a
    side-by-side run might not pay."""
    dirs = [str(Path(tree) / d) for d in ("cam", "sim", "kernels") if (Path(tree) / d).is_dir()]
    if dirs:
        subprocess.run([sys.executable, "-m", "compileall", "-q", "-j", "0", *dirs], check=True,
                       stdout=subprocess.DEVNULL)
