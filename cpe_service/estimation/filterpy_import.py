"""Import filterpy without loading scipy.stats until something needs it.

filterpy's package ``__init__`` imports every subpackage, and
``filterpy/stats/stats.py`` runs ``from scipy.stats import norm,
multivariate_normal`` at module level.  scipy.stats (with scipy.sparse,
scipy.optimize, scipy.integrate, ... that it pulls in) costs about 43 MiB of
resident memory and 0.4 s of start-up on these machines: more than a third
of the daemon.  filterpy's Kalman filters bind only ``filterpy.stats.logpdf``,
and the UKF calls it only from its ``log_likelihood`` property, which CPE
never reads.

:func:`filterpy_kalman` imports filterpy with ``filterpy.stats`` deferred:
while filterpy's ``__init__`` runs, ``sys.modules["filterpy.stats"]`` holds
a placeholder whose ``logpdf`` (and any other attribute) loads the real
module on first use.  Afterwards the placeholder leaves ``sys.modules``, so
``import filterpy.stats`` anywhere later imports the real module as usual,
and ``filterpy.stats.X`` through the package attribute forwards to it.
Behaviour is unchanged; only the cost moves to the first caller that needs
it.  If filterpy or scipy.stats is already imported there is nothing to
save and filterpy is imported normally.

``filterpy.discrete_bayes`` is deferred the same way: it imports
scipy.ndimage (0.17 s of the daemon's start-up, issue 14) for histogram
filters that CPE never runs.
"""

from __future__ import annotations

import importlib
import sys
import threading
import types

_STATS = "filterpy.stats"
_DEFERRED = (_STATS, "filterpy.discrete_bayes")  # subpackages that filterpy's __init__ imports, CPE never uses
_lock = threading.Lock()


def _real(name: str) -> types.ModuleType:
    """The real module ``name`` (imported on first call)."""
    module = sys.modules.get(name)
    if isinstance(module, _Deferred):
        raise ImportError(f"{name} was used while filterpy itself was being imported")
    return importlib.import_module(name)


def _real_stats() -> types.ModuleType:
    """The real ``filterpy.stats`` (imported on first call)."""
    return _real(_STATS)


class _Deferred(types.ModuleType):
    """Stands in for a filterpy subpackage; every attribute comes from the real module."""

    def __getattr__(self, name: str):
        if name.startswith("__"):
            # the import machinery probes __path__, __spec__, ... : not the real module's
            raise AttributeError(name)
        return getattr(_real(self.__name__), name)


def _logpdf(*args, **kwargs):
    # the name filterpy's filters bind at import: the real logpdf, loaded on first call
    return _real_stats().logpdf(*args, **kwargs)


def filterpy_kalman() -> types.ModuleType:
    """``filterpy.kalman``, imported without loading scipy.stats."""
    with _lock:
        if "filterpy" in sys.modules or "scipy.stats" in sys.modules:
            return importlib.import_module("filterpy.kalman")
        placeholders = {
            name: _Deferred(name, f"{name}, loaded on first use (see cpe_service.estimation.filterpy_import)")
            for name in _DEFERRED
        }
        placeholders[_STATS].logpdf = _logpdf
        sys.modules.update(placeholders)
        try:
            return importlib.import_module("filterpy.kalman")
        finally:
            for name, placeholder in placeholders.items():
                if sys.modules.get(name) is placeholder:
                    del sys.modules[name]


def filterpy_common() -> types.ModuleType:
    """``filterpy.common``, imported without loading scipy.stats."""
    filterpy_kalman()
    return importlib.import_module("filterpy.common")
