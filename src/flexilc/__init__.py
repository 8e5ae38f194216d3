"""flexilc: flexible-time economic iterative learning control.

The general method lives in :mod:`flexilc.core`; the paper's airborne-wind-energy case in
:mod:`flexilc.cases.awe`. The most used names are re-exported here.
"""

from .core import *  # noqa: F403 - the core's public API, listed in its __all__
from .core import __all__ as _core_all

__version__ = "0.1.0"
__all__ = list(_core_all) + ["__version__"]
