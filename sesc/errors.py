"""Errors and warnings of the sesc package (every error is a ValueError subclass)."""


class SescError(ValueError):
    """Base class of every sesc input error."""


class UrdfError(SescError):
    """A URDF that breaks the model (no root, a cycle, an unknown joint type, a negative mass,
    ...). The message names the offending element."""


class UrdfWarning(UserWarning):
    """Something odd in a URDF that the SESC does not need (an impossible rotational inertia, an
    inverted joint limit, ...): accepted, and said once per oddity (also in `tree.warnings`)."""


class SescInputError(SescError):
    """A bad argument to a SESC function (shape, dtype, unknown frame name, ...)."""


class IdentificationError(SescError):
    """Identification cannot proceed: too few or degenerate postures."""
