"""Keep asammdf out of `import can` in processes that never write MF4.

python-can imports its MF4 backend, asammdf (and with it pandas), at `import can` whenever
asammdf is installed. That is about 0.45 s at the start of every process that imports can: the
plant process, each `eha` command, each lockstep session, each worker of a campaign. Only
`tools.outputs.mf4` uses MF4.

`install()` puts a finder first on `sys.meta_path` that refuses asammdf to one importer,
python-can's `can.io.mf4`, once, and then removes itself. python-can takes the refusal as
"asammdf not installed" and leaves its MF4 classes inert. Any other importer of asammdf gets it
as usual, and `tools.outputs.mf4.mf4_backend()` imports asammdf and reloads `can.io.mf4` so that the
MF4 classes work from then on. Nothing happens when `can` is already imported.
"""

from __future__ import annotations

import sys
from importlib.abc import MetaPathFinder

_IMPORTER = "can.io.mf4"


class _RefuseToPythonCan(MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname != "asammdf":
            return None
        frame = sys._getframe(1)
        while frame is not None:
            if frame.f_globals.get("__name__") == _IMPORTER:
                uninstall()
                raise ImportError("asammdf is imported only where MF4 is used (eha_common.deferred_asammdf)")
            frame = frame.f_back
        return None


_FINDER = _RefuseToPythonCan()


def install() -> None:
    """Arm the finder, unless python-can is already imported (then there is nothing to save)."""
    if "can" in sys.modules or _FINDER in sys.meta_path:
        return
    sys.meta_path.insert(0, _FINDER)


def uninstall() -> None:
    if _FINDER in sys.meta_path:
        sys.meta_path.remove(_FINDER)
