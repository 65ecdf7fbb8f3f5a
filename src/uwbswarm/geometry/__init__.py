"""uwbswarm.geometry: frames, Fisher information, CRLB, DOP and anchor-constellation checks.

Pure geometry with no I/O; imports only :mod:`uwbswarm.errors`.
"""

import lazy_loader

# Names load on first use (the stub __init__.pyi lists them), so that a command importing one small part
# (the anchor frame of the solvers' options) does not pay for pymap3d and the Fisher information.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
