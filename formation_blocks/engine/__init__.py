"""The compiled engine: any python-control system as one CasADi model, integrated fast.

Domain-free: it imports only the block framework (``formation_blocks.core``).
``model`` holds :class:`CompiledModel`, :func:`simulate` and :func:`linearize`;
``codegen`` generates and caches C (the swarm kernels and the compiled step);
``memory`` and ``nogc`` keep large runs cheap.
"""

from formation_blocks.engine import model as _model
from formation_blocks.engine.model import *  # noqa: F403  the public names of the model

__all__ = list(_model.__all__)
