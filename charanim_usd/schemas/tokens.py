"""Token constants of the charanim schemas: type names, property names and allowed values.

Every module that authors or reads a charanim prim uses these names, never spelled-out strings;
``tests/test_schemas.py`` checks them against ``generatedSchema.usda`` both ways.
"""

from __future__ import annotations

# schema type names
CONTOUR = "CharanimContour"
SILHOUETTE = "CharanimSilhouette"
CORRESPONDENCES = "CharanimCorrespondences"
FIT_API = "CharanimFitAPI"
SCHEMA_TYPES = (CONTOUR, SILHOUETTE, CORRESPONDENCES, FIT_API)

# CharanimContour
POINTS_PX = "charanim:pointsPx"
ARC_LENGTH = "charanim:arcLength"
IMAGE = "charanim:image"
IMAGE_RESOLUTION = "charanim:imageResolution"
PIXEL_TO_STAGE = "charanim:pixelToStage"
MASK_SOURCE = "charanim:maskSource"
MASK_FILE = "charanim:maskFile"
PLANE_DEPTH = "charanim:planeDepth"
MASK_SOURCE_ALPHA = "alpha"
MASK_SOURCE_MASK = "mask"
MASK_SOURCE_BACKGROUND_KEY = "backgroundKey"
MASK_SOURCES = (MASK_SOURCE_ALPHA, MASK_SOURCE_MASK, MASK_SOURCE_BACKGROUND_KEY)

# CharanimSilhouette
VERTEX_INDICES = "charanim:vertexIndices"
MESH_POINT_OFFSETS = "charanim:meshPointOffsets"
MESHES = "charanim:meshes"

# CharanimCorrespondences
SILHOUETTE_POSITIONS = "charanim:silhouettePositions"
CONTOUR_PARAMETERS = "charanim:contourParameters"
CONTOUR_INDICES = "charanim:contourIndices"
SOURCES = "charanim:sources"
NAMES = "charanim:names"
CONTOUR_REL = "charanim:contour"
SILHOUETTE_REL = "charanim:silhouette"

# CharanimFitAPI
FIT_TEMPLATE = "charanim:fit:template"
FIT_IMAGE = "charanim:fit:image"
FIT_PARAMETERS = "charanim:fit:parameters"
FIT_VERSION = "charanim:fit:version"
FIT_SILHOUETTE_IOU = "charanim:fit:silhouetteIoU"
FIT_JOINTS = "charanim:fit:joints"
FIT_THICKNESS_RATIOS = "charanim:fit:thicknessRatios"
FIT_VERDICT = "charanim:fit:verdict"
FIT_QUALITY = "charanim:fit:quality"
VERDICT_PASS = "pass"
VERDICT_WARN = "warn"
VERDICT_FAIL = "fail"
VERDICTS = (VERDICT_PASS, VERDICT_WARN, VERDICT_FAIL)
FIT_ATTRIBUTES = (
    FIT_TEMPLATE,
    FIT_IMAGE,
    FIT_PARAMETERS,
    FIT_VERSION,
    FIT_SILHOUETTE_IOU,
    FIT_JOINTS,
    FIT_THICKNESS_RATIOS,
    FIT_VERDICT,
    FIT_QUALITY,
)

PROPERTY_NAMES = (
    POINTS_PX,
    ARC_LENGTH,
    IMAGE,
    IMAGE_RESOLUTION,
    PIXEL_TO_STAGE,
    MASK_SOURCE,
    MASK_FILE,
    PLANE_DEPTH,
    VERTEX_INDICES,
    MESH_POINT_OFFSETS,
    MESHES,
    SILHOUETTE_POSITIONS,
    CONTOUR_PARAMETERS,
    CONTOUR_INDICES,
    SOURCES,
    NAMES,
    CONTOUR_REL,
    SILHOUETTE_REL,
    *FIT_ATTRIBUTES,
)

# values of charanim:sources
SOURCE_USER = "user"
SOURCE_ANNOTATION = "annotation"
SOURCE_AUTO = "auto"
PAIR_SOURCES = (SOURCE_USER, SOURCE_ANNOTATION, SOURCE_AUTO)
