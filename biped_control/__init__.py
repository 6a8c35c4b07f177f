# biped_sim points numba's on-disk cache at its keyed folder (NUMBA_CACHE_DIR, read when numba
# is first imported); it must be imported before any compiled module of this package is
import biped_sim  # noqa: F401
