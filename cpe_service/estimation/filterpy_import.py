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
"""

from __future__ import annotations

import importlib
import sys
import threading
import types

_STATS = "filterpy.stats"
_lock = threading.Lock()


def _real_stats() -> types.ModuleType:
    """The real ``filterpy.stats`` (imported on first call)."""
    module = sys.modules.get(_STATS)
    if isinstance(module, _DeferredStats):
        raise ImportError("filterpy.stats was used while filterpy itself was being imported")
    return importlib.import_module(_STATS)


class _DeferredStats(types.ModuleType):
    """Stands in for ``filterpy.stats``; every attribute comes from the real module."""

    def __getattr__(self, name: str):
        if name.startswith("__"):
            # the import machinery probes __path__, __spec__, ... : not the real module's
            raise AttributeError(name)
        return getattr(_real_stats(), name)


def _logpdf(*args, **kwargs):
    # the name filterpy's filters bind at import: the real logpdf, loaded on first call
    return _real_stats().logpdf(*args, **kwargs)


def filterpy_kalman() -> types.ModuleType:
    """``filterpy.kalman``, imported without loading scipy.stats."""
    with _lock:
        if "filterpy" in sys.modules or "scipy.stats" in sys.modules:
            return importlib.import_module("filterpy.kalman")
        placeholder = _DeferredStats(_STATS, "filterpy.stats, loaded on first use (see cpe_service.estimation.filterpy_import)")
        placeholder.logpdf = _logpdf
        sys.modules[_STATS] = placeholder
        try:
            return importlib.import_module("filterpy.kalman")
        finally:
            if sys.modules.get(_STATS) is placeholder:
                del sys.modules[_STATS]


def filterpy_common() -> types.ModuleType:
    """``filterpy.common``, imported without loading scipy.stats."""
    filterpy_kalman()
    return importlib.import_module("filterpy.common")
