"""The compiled kernels: the ``njit`` decorator every owner module uses, their first
compilation, whether the disk cache has them, and its invalidation across modules (issue 24,
point 6; issue 23).

Each paper equation on the hot path is one numba kernel in the module that owns it
(control/gains.py eqs. (10)-(12), control/estimator.py eq. (8), control/feedforward.py eq. (7),
control/compliance.py eq. (9), model/kinematics.py the FK/IK/Jacobian, ...), decorated with
:func:`njit`; the fused ticks (:mod:`scitdog_cli.control.outer_tick`,
:mod:`scitdog_cli.backends.sim.tick`) compose them. Without numba (not installed, or
``SCITDOG_NO_NUMBA=1``) :func:`njit` returns the plain Python function: the same arithmetic,
slowly.

numba's ``cache=True`` keys a function's cache on its own source file only: a kernel compiled
together with kernels of other modules (a composition inlines its callees) keeps their old code
after they change. :func:`invalidate_stale` (run when this module is imported, before any
kernel is loaded) therefore keeps a digest of every kernel source (:data:`KERNEL_SOURCES`) in
each cache directory and deletes the package's cached kernels there when the digest differs.

:func:`watch_compiles` uses numba's documented event API (``numba.core.event``, kind
``numba:compile``, which fires for real compilations only, not for cache loads);
:func:`kernels_cached` reads the cache's index files as numba's cache notes lay them out.
"""
from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

__all__ = ["AVAILABLE", "njit", "KERNEL_SOURCES", "CORE_KERNELS", "available", "sources_digest",
           "invalidate_stale", "kernels_cached", "watch_compiles"]

AVAILABLE = False
if os.environ.get("SCITDOG_NO_NUMBA", "") not in ("1", "true", "yes"):
    try:
        import numba as _nb
        AVAILABLE = True
    except Exception:  # pragma: no cover - depends on the environment
        AVAILABLE = False


def njit(fn):
    """numba ``njit(cache=True, fastmath=False, nogil=True, error_model="numpy")`` when numba is
    available (no reassociation, no FMA contraction: the operations in the written order),
    else ``fn`` itself."""
    return _nb.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")(fn) if AVAILABLE else fn


#: the package's root directory (the kernel sources are named relative to it)
PKG = Path(__file__).resolve().parents[1]
#: every module that defines compiled kernels (relative to the package root)
KERNEL_SOURCES = ("model/kinematics.py", "model/leg_dynamics.py", "model/motor_electrics.py",
                  "model/transmission.py", "control/gains.py", "control/estimator.py",
                  "control/feedforward.py", "control/compliance.py", "control/contact.py",
                  "control/inner_loop.py", "control/leg_controller.py", "control/outer_tick.py",
                  "backends/sim/tick.py", "analysis/settle.py", "experiments/protocol.py", "engine/segment.py")
#: the kernels every simulated run calls, by source (the fused ticks and what they call)
CORE_KERNELS = {"control/outer_tick.py": ("outer_pre", "outer_post"),
                "backends/sim/tick.py": ("fw_tick", "substep", "period_end", "period", "truth"),
                "control/inner_loop.py": ("firmware_tick", "winding_advance"),
                "control/estimator.py": ("estimator_zoh",),
                "control/contact.py": ("contact_normal",),
                "engine/segment.py": ("segment",)}
STAMP = "scitdog_kernels.sha256"


def available() -> bool:
    """Whether numba compiles anything here (installed and not disabled by SCITDOG_NO_NUMBA)."""
    return bool(AVAILABLE)


def _cache_dirs(src: Path) -> list[Path]:
    """Where numba keeps the cache of ``src``: below ``$NUMBA_CACHE_DIR`` when set, else the
    ``__pycache__`` beside it, else (a read-only install) the user-wide cache; the first and the
    last as ``<dir name>_<sha1 of the dir's path>``."""
    d = src.resolve().parent
    sub = f"{d.name}_{hashlib.sha1(str(d).encode()).hexdigest()}"
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return [Path(env) / sub]
    return [d / "__pycache__", Path.home() / ".cache" / "numba" / sub]


def sources_digest(root: Path = PKG, sources: tuple[str, ...] = KERNEL_SOURCES) -> str:
    """sha256 over the text of every ``sources`` file (:data:`KERNEL_SOURCES`; in that order)."""
    h = hashlib.sha256()
    for rel in sources:
        p = root / rel
        h.update(rel.encode() + b"\0")
        h.update(p.read_bytes() if p.exists() else b"")
    return h.hexdigest()


def invalidate_stale(root: Path = PKG, digest: str | None = None,
                     sources: tuple[str, ...] = KERNEL_SOURCES) -> list[Path]:
    """Delete the cached kernels of ``sources`` (``<stem>.*.nbi`` / ``.nbc``) in every
    cache directory whose stamp is not ``digest`` (default :func:`sources_digest`), and stamp
    those directories; returns the deleted files. A directory without a stamp counts as stale
    if it holds any of those files. Errors (a read-only cache) are ignored: numba then falls
    back to its own per-file check."""
    if not AVAILABLE:
        return []
    digest = digest or sources_digest(root, sources)
    by_dir: dict[Path, set[str]] = {}
    first: set[Path] = set()
    for rel in sources:
        src = root / rel
        dirs = _cache_dirs(src)
        first.add(dirs[0])
        for d in dirs:
            by_dir.setdefault(d, set()).add(src.stem)
    gone: list[Path] = []
    for d, stems in by_dir.items():
        stamp = d / STAMP
        try:
            if stamp.is_file() and stamp.read_text().strip() == digest:
                continue
            if not d.is_dir():
                if d not in first:
                    continue
                d.mkdir(parents=True, exist_ok=True)       # stamped before numba writes there
            for stem in stems:
                for pat in (f"{stem}.*.nbi", f"{stem}.*.nbc"):
                    for f in d.glob(pat):
                        f.unlink(missing_ok=True)
                        gone.append(f)
            tmp = d / f"{STAMP}.{os.getpid()}"
            tmp.write_text(digest + "\n")
            os.replace(tmp, stamp)
        except OSError:
            continue
    return gone


def kernels_cached(root: Path = PKG) -> bool:
    """Whether numba's cache holds :data:`CORE_KERNELS` (index files
    ``<module>.<kernel>-<line>.pyXY.nbi``) newer than their source files. True without numba."""
    if not available():
        return True
    for rel, names in CORE_KERNELS.items():
        src = root / rel
        stem, mtime = src.stem, src.stat().st_mtime
        ok = False
        for d in _cache_dirs(src):
            if d.is_dir():
                fresh = {p.name[len(stem) + 1:].rsplit("-", 1)[0] for p in d.glob(f"{stem}.*.nbi")
                         if p.stat().st_mtime >= mtime}
                ok = ok or all(k in fresh for k in names)
        if not ok:
            return False
    return True


class watch_compiles:
    """Calls ``on_start(name)`` and ``on_end(name, seconds)`` around every numba compilation in
    this process while active (a context manager); a no-op without numba."""

    def __init__(self, on_start, on_end) -> None:
        self.on_start, self.on_end = on_start, on_end
        self._listener: object | None = None

    def __enter__(self) -> watch_compiles:
        if not available():
            return self
        from numba.core import event as ev

        outer = self
        t0: dict[int, float] = {}

        class _Listener(ev.Listener):
            def on_start(self, event) -> None:
                t0[id(event.data)] = time.perf_counter()
                outer.on_start(_kernel_name(event))

            def on_end(self, event) -> None:
                dt = time.perf_counter() - t0.pop(id(event.data), time.perf_counter())
                outer.on_end(_kernel_name(event), dt)

        self._listener = _Listener()
        ev.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc) -> None:
        if self._listener is not None:
            from numba.core import event as ev

            ev.unregister("numba:compile", self._listener)
            self._listener = None


def _kernel_name(event) -> str:
    d = event.data.get("dispatcher") if isinstance(event.data, dict) else None
    f = getattr(d, "py_func", None)
    return f"{getattr(f, '__module__', '?').rsplit('.', 1)[-1]}.{getattr(f, '__name__', '?')}"


invalidate_stale()
