"""
The numba engines of the core: how their kernels are compiled, and how a caller picks one.

An engine is a module of the core named ``*_jit`` (:mod:`.raycast_jit`, :mod:`.contact_jit`)
whose kernels do the arithmetic of a numpy twin in the same order. Importing it imports numba;
:func:`engine` returns it, or ``None`` where numba cannot be imported, and the caller keeps its
numpy path. ``jit=None`` (the callers' default) takes numba when it is there, ``jit=True``
requires it, ``jit=False`` refuses it.

Cache: numba writes the compiled code next to the engine's file (``__pycache__``), or, where
the package directory is not writable (an install under ``/opt/ros``), in the user's cache
directory (``~/.cache/numba``), or in ``NUMBA_CACHE_DIR`` if set. Where neither can be written,
the kernels compile once per process instead of loading.
"""

import functools
import importlib
from types import ModuleType
from typing import Callable, Optional


def njit(fn: Callable) -> Callable:
    """
    Compile ``fn`` lazily (on its first call) with an on-disk cache, or without one.

    :param fn: the kernel, in numba's subset of Python.
    :returns: the numba dispatcher (``nogil``).
    """
    import numba

    try:
        return numba.njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # numba found no writable cache directory
        return numba.njit(nogil=True)(fn)


@functools.lru_cache(maxsize=None)
def _load(name: str) -> Optional[ModuleType]:
    try:
        return importlib.import_module(f'.{name}', __package__)
    except ImportError:
        return None


def available(name: str) -> bool:
    """
    Whether the engine ``name`` (``'raycast_jit'``, ``'contact_jit'``) can be used here.

    :param name: the engine module's name in the core.
    :returns: ``True`` when numba imports, so ``jit=None`` runs compiled.
    """
    return _load(name) is not None


def engine(name: str, jit: Optional[bool]) -> Optional[ModuleType]:
    """
    Return the engine ``name`` for ``jit``, or ``None`` for the caller's numpy path.

    :param name: the engine module's name in the core.
    :param jit: numba (``True``), numpy (``False``) or numba where it imports (``None``).
    :returns: the engine module, or ``None``.
    :raises RuntimeError: ``jit=True`` where numba cannot be imported.
    """
    if jit is not None and not jit:
        return None
    kernels = _load(name)
    if kernels is None and jit:
        raise RuntimeError('jit=True needs numba, which cannot be imported here')
    return kernels
