"""asammdf deferred in a service process until an MF4 file is asked for (its start in seconds).

``import can`` imports python-can's MF4 reader and writer, which import asammdf when it is
installed (the ``mf4`` extra), and with it pandas, pyarrow and canmatrix: 1.3-1.5 s of a
service's 3 s of imports on this machine, for a format the service uses only when its frame
log is an ``.mf4``.  ``defer()``, called by a service's entry point before python-can is
imported, makes that import fail at once, so python-can takes its "asammdf is not
installed" branch; ``load()`` (antishuffle.buslog calls it before it checks for, writes or
reads an MF4) lifts the block and runs python-can's MF4 module again, now with asammdf.
The module's classes keep its globals, so the writer python-can registered for ``.mf4``
works after it too.
"""

from __future__ import annotations

import importlib
import sys

_MODULE = "asammdf"
_CAN_MF4 = "can.io.mf4"


def defer() -> bool:
    """Block asammdf's import until ``load()``; False (nothing done) if python-can or
    asammdf is imported already."""
    if "can" in sys.modules or _MODULE in sys.modules:
        return False
    sys.modules[_MODULE] = None   # None in sys.modules: ``import asammdf`` raises ImportError
    return True


def deferred() -> bool:
    return _MODULE in sys.modules and sys.modules[_MODULE] is None


def load() -> None:
    """Lift ``defer()``'s block (if any) and re-run python-can's MF4 module with asammdf.
    Without asammdf installed python-can stays as it was: the caller reports the extra."""
    if not deferred():
        return
    del sys.modules[_MODULE]
    module = sys.modules.get(_CAN_MF4)
    if module is not None:
        importlib.reload(module)
