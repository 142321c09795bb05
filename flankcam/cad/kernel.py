"""The CAD kernel, OpenCascade through OCP (``pip install 'flankcam[cad]'``), loaded on first use.

Everything of :mod:`flankcam.cad` asks :func:`require` before touching OCP, so ``flankcam``
imports and ``--help`` work without it, and a CAD option without it fails in one line that
says what to install. OCP 8 moved the array types (``TColgp_Array2OfPnt`` …) to
``OCP.collections`` (``Array2_gp_Pnt`` …) and dropped ``TopoDS.Face_s``: the helpers here
take whichever the installed OCP has.
"""

from __future__ import annotations

import functools

from flankcam.errors import MissingDependencyError

INSTALL_HINT = "pip install 'flankcam[cad]'"


@functools.cache
def require():
    """The OCP package, imported; MissingDependencyError in one line when it is missing."""
    try:
        import OCP
        from OCP.gp import gp_Pnt  # noqa: F401  (a half-installed wheel fails here)
    except ImportError as exc:
        raise MissingDependencyError(
            f"STEP/IGES need OpenCascade (OCP, not importable: {exc}): {INSTALL_HINT}"
        ) from None
    _quiet()
    return OCP


def available():
    """Whether OpenCascade (OCP) can be imported (the CAD outputs are then written)."""
    try:
        require()
    except MissingDependencyError:
        return False
    return True


def _quiet():
    """OpenCascade's translators print statistics on stdout: only its failures get through."""
    from OCP.Message import Message, Message_Gravity

    for printer in Message.DefaultMessenger_s().Printers():
        printer.SetTraceLevel(Message_Gravity.Message_Fail)


def _array_type(new, old_module, old):
    require()
    try:
        import OCP.collections as collections

        return getattr(collections, new)
    except (ImportError, AttributeError):
        module = __import__(f"OCP.{old_module}", fromlist=[old])
        return getattr(module, old)


def array1_pnt(n):
    """An empty 1-based array of n gp_Pnt."""
    return _array_type("Array1_gp_Pnt", "TColgp", "TColgp_Array1OfPnt")(1, n)


def array2_pnt(rows, cols):
    """An empty 1-based rows × cols array of gp_Pnt."""
    return _array_type("Array2_gp_Pnt", "TColgp", "TColgp_Array2OfPnt")(1, rows, 1, cols)


def array1_real(values):
    """A 1-based array of doubles holding ``values``."""
    arr = _array_type("Array1_double", "TColStd", "TColStd_Array1OfReal")(1, len(values))
    for i, v in enumerate(values, 1):
        arr.SetValue(i, float(v))
    return arr


def array1_int(values):
    """A 1-based array of ints holding ``values``."""
    arr = _array_type("Array1_int", "TColStd", "TColStd_Array1OfInteger")(1, len(values))
    for i, v in enumerate(values, 1):
        arr.SetValue(i, int(v))
    return arr


def as_face(shape):
    """A TopoDS_Shape known to be a face, as a TopoDS_Face (OCP 7: ``TopoDS.Face_s``)."""
    from OCP.TopoDS import TopoDS

    cast = getattr(TopoDS, "Face", None) or TopoDS.Face_s
    return cast(shape)


def as_edge(shape):
    """A TopoDS_Shape known to be an edge, as a TopoDS_Edge."""
    from OCP.TopoDS import TopoDS

    cast = getattr(TopoDS, "Edge", None) or TopoDS.Edge_s
    return cast(shape)


def shape_key(shape):
    """A hash equal for the same sub-shape whatever its orientation (``IsSame``); OCP 7
    spells it ``HashCode``. Equal keys may still be different shapes: check ``IsSame``."""
    code = getattr(shape, "HashCode", None)
    return code(2**31 - 1) if code is not None else hash(shape)


class ShapeSet:
    """Sub-shapes collected once each (``IsSame``), each with a list of what it belongs to."""

    def __init__(self):
        self._buckets = {}

    def add(self, shape, owner):
        """Record that ``owner`` has ``shape``."""
        bucket = self._buckets.setdefault(shape_key(shape), [])
        for known, owners in bucket:
            if known.IsSame(shape):
                owners.append(owner)
                return
        bucket.append((shape, [owner]))

    def __contains__(self, shape):
        return any(known.IsSame(shape) for known, _o in self._buckets.get(shape_key(shape), ()))

    def items(self):
        """(shape, owners) of every shape, in the order first added."""
        for bucket in self._buckets.values():
            yield from bucket


def set_static(name, value):
    """Set an OpenCascade interface parameter (``write.step.schema`` …), either OCP's spelling."""
    from OCP.Interface import Interface_Static

    setter = getattr(Interface_Static, "SetCVal_s", None) or Interface_Static.SetCVal
    if not setter(name, str(value)):
        raise RuntimeError(f"OpenCascade refused the parameter {name} = {value!r}")
