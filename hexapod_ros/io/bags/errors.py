"""The one error of the bag layer: :class:`BagError`."""
from __future__ import annotations

__all__ = ["BagError"]


class BagError(ValueError):
    """A bag that cannot be read or written as the contract says: the message names the bag and the fault."""
