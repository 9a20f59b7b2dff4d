"""Label computation on numpy arrays only (never imports bpy)."""
