"""Object database: procedural CAD generators, ShapeNet importer, ObjectDatabase."""
