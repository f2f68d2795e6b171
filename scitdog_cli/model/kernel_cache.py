"""The compiled kernels' first compilation: what it compiles, whether the cache has it, and a
hook that reports each compilation (issue 24, point 6).

:mod:`scitdog_cli._kernels` and :mod:`scitdog_cli._fused` compile on first call with numba's
``cache=True``: the first run on a machine waits for them, later runs load them from the cache
in milliseconds. :func:`watch_compiles` uses numba's documented event API (``numba.core.event``,
kind ``numba:compile``, which fires for real compilations only, not for cache loads);
:func:`kernels_cached` reads the cache's index files as numba's cache notes lay them out.
"""
from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

from .. import _fused, _kernels

#: the kernels every simulated run calls, by module (the fused tick and what it calls)
CORE_KERNELS = {"_fused": ("outer_pre", "outer_post", "fw_tick", "substep", "period_end", "truth"),
                "_kernels": ("_firmware_tick", "_winding_advance", "_estimator_zoh", "_contact_normal")}


def available() -> bool:
    """Whether numba compiles anything here (installed and not disabled by SCITDOG_NO_NUMBA)."""
    return bool(_kernels.AVAILABLE)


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


def kernels_cached() -> bool:
    """Whether numba's cache holds :data:`CORE_KERNELS` (index files
    ``<module>.<kernel>-<line>.pyXY.nbi``) newer than their source files. True without numba."""
    if not available():
        return True
    for mod in (_fused, _kernels):
        src = Path(mod.__file__ or "")
        stem, mtime = src.stem, src.stat().st_mtime
        ok = False
        for d in _cache_dirs(src):
            if d.is_dir():
                fresh = {p.name[len(stem) + 1:].rsplit("-", 1)[0] for p in d.glob(f"{stem}.*.nbi")
                         if p.stat().st_mtime >= mtime}
                ok = ok or all(k in fresh for k in CORE_KERNELS[stem])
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
