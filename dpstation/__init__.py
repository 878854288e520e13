"""dpstation: DP simulator, control computer and operator station for a supply vessel in ice."""

from dpstation import _numba_cache

__version__ = "0.1.0"

_numba_cache.configure()
