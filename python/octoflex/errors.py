"""Exceptions raised by octoflex. Every message says what was wrong and how to fix it."""


class OctoflexError(Exception):
    """Base class of every octoflex error."""


class InputError(OctoflexError, ValueError):
    """A bad argument, scene key or value."""


class MeshError(InputError):
    """The surface mesh is empty, open, non-manifold, inconsistently oriented or has NaN."""


class MaterialError(InputError):
    """A material parameter is out of range (E <= 0, nu outside (-1, 0.5), rho <= 0)."""


class MemoryLimitError(InputError, MemoryError):
    """The requested max_level would not fit in memory (estimated before allocating)."""


class ConvergenceError(OctoflexError, RuntimeError):
    """An iterative solve did not reach its tolerance within its iteration budget."""


class DivergenceError(OctoflexError, RuntimeError):
    """A step produced NaN/inf; the step was rejected and the state kept."""


class SingularSystemError(OctoflexError, RuntimeError):
    """The system is singular (e.g. a static solve of a body with no fixed point)."""


class StateFileError(OctoflexError, ValueError):
    """A saved state file is truncated, corrupted, of another version, or not a state file."""


class BusyError(OctoflexError, RuntimeError):
    """Another thread is stepping, solving or changing the simulation, and the call was
    made with ``blocking=False`` (leave the default ``blocking=True`` to wait its turn)."""


class InternalError(OctoflexError, RuntimeError):
    """A bug in octoflex (a Rust panic caught at the boundary). Please report it."""


class OctoflexWarning(UserWarning):
    """Something was repaired or cut and the result may differ from what was meant: a mesh
    filled by the winding number, labels that reach the image border."""
