"""regpn: supershape geometry, synthetic data and the Reg-PointNet++ family of regressors.

Heavy modules (torch models) load lazily: ``import regpn`` stays cheap.
"""
from .errors import CheckpointError

__version__ = "0.1.0"


def load_default(name: str = "default"):
    """The shipped regressor (see :mod:`regpn.predict`)."""
    from .predict import load_default as _load

    return _load(name)


__all__ = ["load_default", "CheckpointError", "__version__"]
