"""Object database: procedural CAD generators, ShapeNet importer, ObjectDatabase.

>>> from data.objects import ObjectDatabase
>>> db = ObjectDatabase.ensure(data.paths.default_object_db(0))   # builds on first use
>>> mug = db.models("mug", "train")[0]; mug.visual_mesh(), mug.collision_meshes(), mug.handle_mesh()
"""

from data.objects.database import THESIS_COUNTS, ObjectDatabase
from data.objects.model import Material, ObjectModel, VisualPart

__all__ = ["THESIS_COUNTS", "Material", "ObjectDatabase", "ObjectModel", "VisualPart"]
