"""On-disk formats: map store, anchor store, EXR, PLY, USD, schema validation."""
