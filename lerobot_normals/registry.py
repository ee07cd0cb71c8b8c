"""One small registry for the pluggable parts (normal estimators, camera models, background and mask
sources, SSL methods).

The diffusers/timm habit: one class per backend, registered under a name by a decorator, built by
name through one entry point, and a clear error naming what is available. A name is taken once:
registering another class under it is refused. Registering the same class under it again is refused
too, unless the registry is made with ``idempotent=True`` (then it is a no-op): the normal estimator
registry is, because its public ``register_estimator`` always accepted that (a plugin module imported
twice, a test fixture run twice); the others keep refusing it, as they did.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["Registry"]


class Registry[T](dict[str, type[T]]):
    """``name -> class``; ``kind`` names the registered things in error messages.

    ``idempotent``: registering the class a name already holds again is a no-op instead of an error.
    """

    def __init__(self, kind: str, *, idempotent: bool = False) -> None:
        super().__init__()
        self.kind = kind
        self.idempotent = idempotent

    def register(self, name: str) -> Callable[[type[T]], type[T]]:
        """Class decorator: registers the class under ``name`` and sets its ``name`` attribute."""

        def wrap(cls: type[T]) -> type[T]:
            if name in self and not (self.idempotent and self[name] is cls):
                raise ValueError(
                    f"{self.kind} {name!r} is already registered ({self[name].__name__}); "
                    f"register {cls.__name__} under another name"
                )
            cls.name = name
            self[name] = cls
            return cls

        return wrap

    def get_class(self, name: str) -> type[T]:
        if name not in self:
            raise ValueError(f"unknown {self.kind} {name!r}; available: {sorted(self)}")
        return self[name]

    def build(self, name: str, *args: Any, **kwargs: Any) -> T:
        """An instance of the class registered as ``name``."""
        return self.get_class(name)(*args, **kwargs)
