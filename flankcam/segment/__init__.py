"""Stage 2 (whole parts): a cloud of a whole part split into faces, before each face is
recognised (:mod:`flankcam.recognize`). See :mod:`.regions` for the method."""

from flankcam.segment.regions import (
    face_sample,
    pca_normals,
    point_areas,
    point_spacing,
    principal_curvatures,
    segment_cloud,
    spatial_order,
    thin,
)

__all__ = ["face_sample", "pca_normals", "point_areas", "point_spacing", "principal_curvatures",
           "segment_cloud", "spatial_order", "thin"]
