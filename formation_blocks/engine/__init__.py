"""The compiled engine: any python-control system as one CasADi model, integrated fast.

Domain-free: it imports only the block framework (``formation_blocks.core``).
``model`` holds :class:`CompiledModel`, :func:`simulate` and :func:`linearize`;
``codegen`` generates and caches C (the swarm kernels and the compiled step);
``memory`` and ``nogc`` keep large runs cheap.
"""

from formation_blocks.engine.model import (
    DEFAULT_DT,
    CompiledModel,
    RunStatus,
    SimulationError,
    compile_model,
    compile_stats,
    linearize,
    simulate,
)

__all__ = [
    "CompiledModel",
    "compile_model",
    "simulate",
    "linearize",
    "SimulationError",
    "RunStatus",
    "DEFAULT_DT",
    "compile_stats",
]
