"""Taichi for dexelmill: started once per process, on the CPU or a GPU.

``init(arch="cpu", threads=None)`` starts Taichi (cpu | cuda | vulkan | auto; a GPU that is
not present falls back to the CPU with one line on stderr); ``timings()`` gives the start-up
and kernel-build seconds and the arch.  ``_ti`` is the taichi module once started, ``_state``
the per-process state the kernel modules share (arch, threads, built kernels, GPU fields).
Only the modules of ``kernels/`` import this.
"""
import contextlib
import ctypes.util
import io
import os
import sys
import threading
import time

_ti = None
#: Held around every kernel call: Taichi compiles and launches one kernel at a time per process
#: (a first call compiling in one thread while another thread launches fails with "Kernels
#: cannot call other kernels"); launches hold the GIL anyway, so nothing is lost.
LAUNCH = threading.RLock()
_state: dict = {"arch": None, "threads": None, "init_s": 0.0, "compile_s": 0.0,
                "kernels": {}, "requested": None}


def _gpu_present(arch: str) -> bool:
    if arch == "cuda":
        return ctypes.util.find_library("cuda") is not None or os.path.exists("/dev/nvidia0")
    if arch == "vulkan":
        return ctypes.util.find_library("vulkan") is not None
    return True


def _quiet_source_positions() -> None:
    """Skip Taichi's per-statement source excerpts while it turns a kernel's Python into IR.

    Taichi formats, for every statement of every kernel it builds, the source line with a
    caret underline (textwrap), only for its own error messages: about half of the Python
    work of building a kernel, paid again at every process start because the offline cache
    is looked up after that step.  With ``DEXELMILL_TAICHI_DEBUG=1`` the excerpts stay
    (Taichi's compile errors then point at the kernel line).  Without them the cache key no
    longer depends on line numbers and file paths either, so the cache survives edits
    elsewhere in a kernel's module and other checkouts."""
    if os.environ.get("DEXELMILL_TAICHI_DEBUG"):
        return
    try:
        from taichi.lang.ast import ast_transformer_utils as _atu
        ctx = getattr(_atu, "ASTTransformerContext", None)
        if ctx is not None and hasattr(ctx, "get_pos_info"):
            ctx.get_pos_info = lambda self, node: ""
    except Exception:  # noqa: BLE001 - a speed-up only; Taichi's own behaviour otherwise
        pass


def _frame_line(frame):
    """The source line a frame is executing (what ``inspect.getframeinfo(frame)[3][0]``
    holds), from linecache."""
    import linecache
    return linecache.getline(frame.f_code.co_filename, frame.f_lineno)


@contextlib.contextmanager
def _quick_frame_info():
    """While Taichi is imported, ``inspect.getframeinfo`` of a frame reads just its line.

    Each ``@ti.func`` / ``@ti.kernel`` asks whether it is defined in a class body by looking
    at the source line of a caller's frame with ``inspect.getframeinfo``, which also maps the
    file to its module by scanning ``sys.modules`` and resolving paths: about 0.3 s of CPU
    for the ~140 functions Taichi defines at import and the kernels dexelmill builds, more
    with many modules loaded.  The answer only needs the line (Taichi matches it against
    ``class ...`` / ``@data_oriented``), which linecache gives directly."""
    import inspect
    orig = inspect.getframeinfo

    def getframeinfo(frame, context=1):
        if context == 1 and inspect.isframe(frame):
            return inspect.Traceback(frame.f_code.co_filename, frame.f_lineno,
                                     frame.f_code.co_name, [_frame_line(frame)], 0)
        return orig(frame, context)
    inspect.getframeinfo = getframeinfo
    try:
        yield
    finally:
        inspect.getframeinfo = orig


def _quick_inside_class() -> None:
    """Taichi's class-body test for the kernels built later, on the frame's line alone
    (see :func:`_quick_frame_info`); ``DEXELMILL_TAICHI_DEBUG=1`` keeps Taichi's own."""
    try:
        from taichi.lang import kernel_impl as _ki
        pats = _ki._KERNEL_CLASS_STACKFRAME_STMT_RES
        if not callable(getattr(_ki, "_inside_class", None)):
            return
    except Exception:  # noqa: BLE001 - a speed-up only
        return

    def _inside_class(level_of_class_stackframe):
        try:
            # called where Taichi calls its own: the same frame depth
            line = _frame_line(sys._getframe(level_of_class_stackframe)).strip()
            return any(p.match(line) for p in pats)
        except Exception:  # noqa: BLE001 - as Taichi: not in a class
            return False
    _ki._inside_class = _inside_class


def init(arch: str = "cpu", threads=None) -> str:
    """Start Taichi once for this process on ``arch`` (cpu | cuda | vulkan | auto).

    A GPU arch that is not present falls back to the CPU with a one-line message on stderr.
    Later calls with another arch keep the first one (Taichi starts once per process).
    Returns the arch actually used ("cpu", "cuda" or "vulkan").
    """
    arch = (arch or "cpu").lower()
    if arch in ("x64", "cpu"):
        arch = "cpu"
    if arch in ("auto", "gpu"):
        arch = "cuda" if _gpu_present("cuda") else "cpu"
    if arch not in ("cpu", "cuda", "vulkan"):
        raise ValueError(f"unknown arch {arch!r} (cpu, cuda, vulkan, auto)")
    if _ti is not None:
        return _state["arch"]
    with LAUNCH:    # one start, whichever thread asks first
        if _ti is not None:
            return _state["arch"]
        return _start(arch, threads)


def _start(arch: str, threads) -> str:
    global _ti
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")
    if threads is None and os.environ.get("DEXELMILL_THREADS"):
        threads = int(os.environ["DEXELMILL_THREADS"])
    t0 = time.perf_counter()
    debug = bool(os.environ.get("DEXELMILL_TAICHI_DEBUG"))
    with (contextlib.nullcontext() if debug else _quick_frame_info()):
        import taichi as ti
    if not debug:
        _quick_inside_class()
    _quiet_source_positions()
    want = arch
    if arch != "cpu" and not _gpu_present(arch):
        print(f"dexelmill: no {arch} device found; running the sweep on the CPU", file=sys.stderr)
        arch = "cpu"
    kw = dict(log_level="error", offline_cache=True)
    if threads:
        kw["cpu_max_num_threads"] = int(threads)
    with contextlib.redirect_stdout(io.StringIO()):
        ti.init(arch={"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}[arch], **kw)
    # the root struct module is built now, on this thread: Taichi asserts that it is built on
    # the thread that started it, and a first kernel call may come from another thread
    ti.lang.impl.get_runtime().materialize()
    got = ti.lang.impl.current_cfg().arch
    actual = {ti.x64: "cpu", ti.cuda: "cuda", ti.vulkan: "vulkan"}.get(got, str(got))
    if actual != arch:
        print(f"dexelmill: {arch} unavailable; running the sweep on the CPU", file=sys.stderr)
    _ti = ti
    _state.update(arch=actual, requested=want, threads=threads or os.cpu_count(),
                  init_s=time.perf_counter() - t0)
    return actual


def timings() -> dict:
    """Taichi start-up and compilation times of this process (seconds) and the arch."""
    return {"init_s": _state["init_s"], "compile_s": _state["compile_s"],
            "arch": _state["arch"], "threads": _state["threads"]}



__all__ = ["init", "timings"]
