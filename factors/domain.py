"""The one exception a model raises when it refuses its inputs.

``ModelDomainError`` means: the arguments are well formed (shapes, types, finiteness as
documented), but these parameter values or points lie outside the region where the model
is defined or can be evaluated: a ground point behind the camera, a CCD bending angle
above its limit, a ray that misses the ellipsoid, an iteration (ground-to-image, ray
intersection) that does not converge, an orbit propagated to non-finite values or
evaluated outside its arc's span. Nothing else raises it.

Malformed arguments (wrong shapes, unknown names, non-finite input, inconsistent lengths)
stay plain ``ValueError`` (or another ValueError subclass). The difference matters to the
optimizer: a ModelDomainError raised while evaluating an LM trial step rejects that step
(graphs.adjustment.optimizer), every other exception propagates as a bug.

It subclasses ValueError, so a caller that treats "the model refuses these inputs" as bad
input (the command line: exit code 2) needs no special case.
"""


class ModelDomainError(ValueError):
    """The inputs are well formed but outside the model's domain (module docstring)."""
