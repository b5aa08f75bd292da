"""Object database: procedural CAD generators, ShapeNet importer, ObjectDatabase.

>>> from data.objects import ObjectDatabase
>>> from data.paths import object_db_root
>>> db = ObjectDatabase.ensure(object_db_root(seed=0))   # builds on first use (~40 s on 2 cores)
>>> mug = db.models("mug", "train")[0]; mug.visual_mesh(), mug.collision_meshes(), mug.handle_mesh()
"""

from data.objects.database import THESIS_COUNTS, ObjectDatabase
from data.objects.model import Material, ObjectModel, VisualPart

__all__ = ["THESIS_COUNTS", "Material", "ObjectDatabase", "ObjectModel", "VisualPart"]
