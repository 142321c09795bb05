"""CAD exchange: rebuilt ruled faces out as STEP/IGES B-spline surfaces (:mod:`.export`), and
the faces of a STEP/IGES part in, sampled exactly for recognition (:mod:`.read`).

OpenCascade (OCP, ``pip install 'flankcam[cad]'``) is loaded only when a function here is
called (:mod:`.kernel`); importing the package needs nothing beyond flankcam's own
dependencies.
"""
