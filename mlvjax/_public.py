"""``expose``: a sub-package's public objects named as its own."""

import types


def expose(namespace: dict) -> None:
    """Give each class and function in a sub-package's ``__all__`` that package as its
    ``__module__`` (``mlvjax.solve.SolverSettings``, not ``mlvjax.solve._settings``), so
    that signatures, reprs, ``help()`` and the API reference show the public path;
    ``pickle`` finds them there too."""
    package = namespace["__name__"]
    for name in namespace["__all__"]:
        obj = namespace[name]
        if isinstance(obj, (type, types.FunctionType)) and obj.__module__.startswith(
            package + "._"
        ):
            obj.__module__ = package
